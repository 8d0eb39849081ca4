//! UTC calendar time from the Unix clock, for names that sort by when they were made
//! (`runs/<mission>-<what>-<yyyymmdd-hhmmss>`). The civil date is Hinnant's `civil_from_days`
//! (proleptic Gregorian calendar); like Unix time, it counts no leap seconds.

/// A UTC instant to the second.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UtcTime {
    /// The year, e.g. 2026.
    pub year: i64,
    /// 1–12.
    pub month: u32,
    /// 1–31.
    pub day: u32,
    /// 0–23.
    pub hour: u32,
    /// 0–59.
    pub minute: u32,
    /// 0–59.
    pub second: u32,
}

impl UtcTime {
    /// The instant `seconds` after 1970-01-01 00:00:00 UTC.
    pub fn from_unix_seconds(seconds: u64) -> UtcTime {
        let (days, rem) = (seconds / 86_400, seconds % 86_400);
        let z = days as i64 + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z - era * 146_097;
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = doy - (153 * mp + 2) / 5 + 1;
        let month = if mp < 10 { mp + 3 } else { mp - 9 };
        UtcTime {
            year: yoe + era * 400 + i64::from(month <= 2),
            // Both bounded by the algorithm: a month is 1–12, a day 1–31.
            month: month as u32,
            day: day as u32,
            hour: (rem / 3600) as u32,
            minute: (rem % 3600 / 60) as u32,
            second: (rem % 60) as u32,
        }
    }

    /// Now, by the system clock (1970-01-01 if that clock is set before the epoch).
    pub fn now() -> UtcTime {
        let seconds =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        UtcTime::from_unix_seconds(seconds)
    }

    /// `yyyymmdd-hhmmss`, which sorts as the instants do (for years 0–9999).
    pub fn compact(&self) -> String {
        format!("{:04}{:02}{:02}-{:02}{:02}{:02}", self.year, self.month, self.day, self.hour, self.minute, self.second)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(seconds: u64) -> (i64, u32, u32, u32, u32, u32) {
        let t = UtcTime::from_unix_seconds(seconds);
        (t.year, t.month, t.day, t.hour, t.minute, t.second)
    }

    #[test]
    fn known_instants_give_their_calendar_dates() {
        assert_eq!(at(0), (1970, 1, 1, 0, 0, 0));
        assert_eq!(at(94_694_399), (1972, 12, 31, 23, 59, 59), "the last second of a leap year");
        assert_eq!(at(951_868_799), (2000, 2, 29, 23, 59, 59), "2000 is a leap year (divisible by 400)");
        assert_eq!(at(951_868_800), (2000, 3, 1, 0, 0, 0));
        assert_eq!(at(1_797_909_171), (2026, 12, 22, 3, 12, 51));
        assert_eq!(at(4_107_499_200), (2100, 2, 28, 12, 0, 0));
        assert_eq!(at(4_107_542_400), (2100, 3, 1, 0, 0, 0), "2100 is not a leap year (divisible by 100)");
    }

    #[test]
    fn the_compact_form_pads_every_field() {
        assert_eq!(UtcTime::from_unix_seconds(0).compact(), "19700101-000000");
        assert_eq!(UtcTime::from_unix_seconds(1_797_909_171).compact(), "20261222-031251");
    }
}
