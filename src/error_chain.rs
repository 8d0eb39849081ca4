//! An error and its sources as one line, the way the binary prints one with anyhow's `{:#}`:
//! for the places that keep an error as text (a study cell's failure, `check`'s key file
//! problems), where the OS error at the end of the chain is usually the cause a user needs.

use std::error::Error;

/// `error`, then each of its sources after `: `.
pub fn chain(error: &dyn Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(&format!(": {cause}"));
        source = cause.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_source_follows_its_error_once() {
        let os = std::io::Error::from_raw_os_error(2);
        let error = std::io::Error::new(std::io::ErrorKind::NotFound, Wrapped(os));
        assert_eq!(chain(&error), "cannot read k.key: No such file or directory (os error 2)");
    }

    /// An error whose only source is an OS error, as the library's errors are built.
    #[derive(Debug)]
    struct Wrapped(std::io::Error);

    impl std::fmt::Display for Wrapped {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("cannot read k.key")
        }
    }

    impl Error for Wrapped {
        fn source(&self) -> Option<&(dyn Error + 'static)> {
            Some(&self.0)
        }
    }
}
