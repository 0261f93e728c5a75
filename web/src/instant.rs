//! Instants as the API takes them: milliseconds since the Unix epoch (a JSON integer) or an
//! RFC 3339 date and time (`2026-12-24T19:00:00Z`, `2026-12-24T20:00:00.250+01:00`).

use ncs_web_core::Time;
use serde_json::Value;

/// The instant `value` names; the error says what is expected.
pub fn parse_instant(field: &str, value: &Value) -> Result<Time, String> {
    match value {
        Value::Number(n) => n.as_i64().map(Time::from_millis).ok_or_else(|| {
            format!("{field} = {n}: expected whole milliseconds since the Unix epoch")
        }),
        Value::String(text) => parse_rfc3339(text).ok_or_else(|| {
            format!(
                "{field} = {text:?}: expected an RFC 3339 date and time such as \
                 2026-12-24T19:00:00Z, or milliseconds since the Unix epoch"
            )
        }),
        other => Err(format!(
            "{field} = {other}: expected milliseconds since the Unix epoch or an RFC 3339 date and time"
        )),
    }
}

fn digits(text: &str, len: usize) -> Option<i64> {
    if text.len() == len && text.bytes().all(|b| b.is_ascii_digit()) {
        text.parse().ok()
    } else {
        None
    }
}

/// `YYYY-MM-DD(T|t| )HH:MM:SS[.fraction](Z|z|±HH:MM)`, in milliseconds since the epoch
/// (fractions beyond milliseconds dropped).
pub fn parse_rfc3339(text: &str) -> Option<Time> {
    let text = text.trim();
    if text.len() < 20 || !text.is_ascii() {
        return None;
    }
    let (date, rest) = text.split_at(10);
    let sep = rest.as_bytes()[0];
    if !matches!(sep, b'T' | b't' | b' ') {
        return None;
    }
    let rest = &rest[1..];
    let year = digits(&date[0..4], 4)?;
    let month = digits(&date[5..7], 2)?;
    let day = digits(&date[8..10], 2)?;
    if &date[4..5] != "-" || &date[7..8] != "-" {
        return None;
    }
    let clock = rest.get(0..8)?;
    let hour = digits(&clock[0..2], 2)?;
    let minute = digits(&clock[3..5], 2)?;
    let second = digits(&clock[6..8], 2)?;
    if &clock[2..3] != ":" || &clock[5..6] != ":" {
        return None;
    }
    let mut rest = &rest[8..];
    let mut millis = 0;
    if let Some(fraction) = rest.strip_prefix('.') {
        let end = fraction
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(fraction.len());
        if end == 0 {
            return None;
        }
        let ms: String = fraction[..end]
            .chars()
            .chain("000".chars())
            .take(3)
            .collect();
        millis = ms.parse::<i64>().ok()?;
        rest = &fraction[end..];
    }
    let offset_minutes = match rest {
        "Z" | "z" => 0,
        _ if rest.len() == 6 && &rest[3..4] == ":" => {
            let sign = match &rest[0..1] {
                "+" => 1,
                "-" => -1,
                _ => return None,
            };
            let (h, m) = (digits(&rest[1..3], 2)?, digits(&rest[4..6], 2)?);
            if h > 23 || m > 59 {
                return None;
            }
            sign * (h * 60 + m)
        }
        _ => return None,
    };
    let leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
    let month_days = [
        31,
        if leap { 29 } else { 28 },
        31,
        30,
        31,
        30,
        31,
        31,
        30,
        31,
        30,
        31,
    ];
    if !(1..=12).contains(&month) || day < 1 || day > month_days[(month - 1) as usize] {
        return None;
    }
    if hour > 23 || minute > 59 || second > 59 {
        return None;
    }
    let days = days_from_civil(year, month, day);
    let seconds = days * 86_400 + hour * 3600 + minute * 60 + second - offset_minutes * 60;
    Some(Time::from_millis(seconds * 1000 + millis))
}

/// Days from 1970-01-01 to the proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(year: i64, month: i64, day: i64) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = if y >= 0 { y } else { y - 399 } / 400;
    let yoe = y - era * 400;
    let mp = (month + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn ms(text: &str) -> Option<i64> {
        parse_rfc3339(text).map(Time::millis)
    }

    #[test]
    fn rfc3339_instants_convert_to_unix_milliseconds() {
        assert_eq!(ms("1970-01-01T00:00:00Z"), Some(0));
        // `date -u -d 2026-12-24T19:00:00Z +%s` gives 1798138800.
        assert_eq!(ms("2026-12-24T19:00:00Z"), Some(1_798_138_800_000));
        assert_eq!(ms("2026-12-24T20:00:00+01:00"), Some(1_798_138_800_000));
        assert_eq!(ms("2026-12-24T18:30:00-00:30"), Some(1_798_138_800_000));
        assert_eq!(ms("2026-12-24t19:00:00.25z"), Some(1_798_138_800_250));
        assert_eq!(ms("2026-12-24 19:00:00.123456Z"), Some(1_798_138_800_123));
        assert_eq!(ms("2024-02-29T00:00:00Z"), Some(1_709_164_800_000));
        assert_eq!(ms("1969-12-31T23:59:59Z"), Some(-1000));
    }

    #[test]
    fn malformed_or_impossible_instants_are_refused() {
        for bad in [
            "",
            "2026-12-24",
            "2026-12-24T19:00:00",
            "2026-13-01T00:00:00Z",
            "2026-02-29T00:00:00Z",
            "2026-12-24T24:00:00Z",
            "2026-12-24T19:60:00Z",
            "2026-12-24T19:00:00.Z",
            "2026-12-24T19:00:00+1:00",
            "2026/12/24T19:00:00Z",
            "tomorrow at noon please",
        ] {
            assert_eq!(ms(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn json_values_are_integers_or_strings() {
        assert_eq!(parse_instant("start", &json!(5)), Ok(Time::from_millis(5)));
        assert_eq!(
            parse_instant("start", &json!("1970-01-01T00:00:01Z")),
            Ok(Time::from_millis(1000))
        );
        let err = parse_instant("start", &json!(1.5)).unwrap_err();
        assert!(err.starts_with("start = 1.5"), "{err}");
        let err = parse_instant("end", &json!("soon")).unwrap_err();
        assert!(err.contains("RFC 3339"), "{err}");
        assert!(parse_instant("end", &json!(null)).is_err());
    }
}
