//! Enumerated settings by name. Each enum has one table of names, written once with
//! [`named_enum!`](crate::named_enum); its `Display` (summaries, messages) and its `FromStr`
//! (the command line, mission files) both read that table, so they cannot disagree, and a
//! text that is not in it is refused with the list of those that are.

/// An enum whose values each have one name.
pub trait Named: Copy + 'static {
    /// Every value, in the order an error message or `--help` lists them.
    const ALL: &'static [Self];

    /// The value's name: kebab-case, as written on the command line and in mission files.
    fn name(self) -> &'static str;
}

/// A text that names no value of a setting.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{value:?}: expected {allowed}")]
pub struct ParseNameError {
    /// The text as given.
    pub value: String,
    /// What is allowed, e.g. `"euler" or "rk4"`.
    pub allowed: String,
}

/// The names of `T`, quoted, as a message lists them: `"a" or "b"`, `"a", "b" or "c"`.
pub fn allowed<T: Named>() -> String {
    let quoted: Vec<String> = T::ALL.iter().map(|value| format!("{:?}", value.name())).collect();
    match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// The value of `T` named `text` (exactly: names are case-sensitive).
pub fn parse<T: Named>(text: &str) -> Result<T, ParseNameError> {
    T::ALL
        .iter()
        .copied()
        .find(|value| value.name() == text)
        .ok_or_else(|| ParseNameError { value: text.to_owned(), allowed: allowed::<T>() })
}

/// Gives a fieldless enum its table of names: [`Named`], and `Display` and `FromStr`
/// (error [`ParseNameError`]) reading it. `ALL` lists the variants in the order written.
///
/// ```
/// #[derive(Debug, Clone, Copy, PartialEq)]
/// enum Pace { Slow, VeryFast }
/// formation_physics::named_enum!(Pace { Slow => "slow", VeryFast => "very-fast" });
///
/// assert_eq!("very-fast".parse::<Pace>(), Ok(Pace::VeryFast));
/// assert_eq!(Pace::Slow.to_string(), "slow");
/// let error = "fast".parse::<Pace>().unwrap_err().to_string();
/// assert_eq!(error, r#""fast": expected "slow" or "very-fast""#);
/// ```
#[macro_export]
macro_rules! named_enum {
    ($ty:ty { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $crate::names::Named for $ty {
            const ALL: &'static [Self] = &[$(Self::$variant),+];

            fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $name),+
                }
            }
        }

        impl ::std::fmt::Display for $ty {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str($crate::names::Named::name(*self))
            }
        }

        impl ::std::str::FromStr for $ty {
            type Err = $crate::names::ParseNameError;

            fn from_str(text: &str) -> ::std::result::Result<Self, Self::Err> {
                $crate::names::parse(text)
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Three {
        A,
        B,
        C,
    }
    crate::named_enum!(Three { A => "a", B => "b-b", C => "c" });

    #[test]
    fn names_round_trip_and_a_wrong_one_lists_them_all() {
        for value in Three::ALL {
            assert_eq!(value.to_string().parse::<Three>(), Ok(*value));
        }
        assert_eq!(Three::B.to_string(), "b-b");
        let error = "B-B".parse::<Three>().unwrap_err();
        assert_eq!(error, ParseNameError { value: "B-B".to_owned(), allowed: r#""a", "b-b" or "c""#.to_owned() });
        assert_eq!(error.to_string(), r#""B-B": expected "a", "b-b" or "c""#);
    }
}
