//! The access levels of thesis Ch. 6: guest, operator ("normal user"), administrator.

use std::fmt;
use std::str::FromStr;

/// What a user may do. Ordered: `Guest < Operator < Admin`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// L0: watch only.
    Guest,
    /// L1: hold the control token, run experiments, tune, book slots, emergency stop.
    Operator,
    /// L2: everything an operator may, plus pre-emption and the audit log.
    Admin,
}

impl Level {
    /// The level's number, 0 to 2.
    pub const fn number(self) -> u8 {
        match self {
            Level::Guest => 0,
            Level::Operator => 1,
            Level::Admin => 2,
        }
    }

    /// The level numbered `n`, if there is one.
    pub const fn from_number(n: u8) -> Option<Level> {
        match n {
            0 => Some(Level::Guest),
            1 => Some(Level::Operator),
            2 => Some(Level::Admin),
            _ => None,
        }
    }

    /// Whether a user of this level may hold the control token.
    pub const fn may_hold_token(self) -> bool {
        !matches!(self, Level::Guest)
    }

    /// The level's name, as in the API: `guest`, `operator`, `admin`.
    pub const fn name(self) -> &'static str {
        match self {
            Level::Guest => "guest",
            Level::Operator => "operator",
            Level::Admin => "admin",
        }
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "L{} ({})", self.number(), self.name())
    }
}

/// A level that is not 0, 1 or 2.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("level {0:?}: expected 0 (guest), 1 (operator) or 2 (admin)")]
pub struct BadLevel(pub String);

impl FromStr for Level {
    type Err = BadLevel;

    fn from_str(s: &str) -> Result<Level, BadLevel> {
        match s {
            "0" | "guest" => Ok(Level::Guest),
            "1" | "operator" => Ok(Level::Operator),
            "2" | "admin" => Ok(Level::Admin),
            _ => Err(BadLevel(s.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_round_trip_and_order() {
        for n in 0..3 {
            let level = Level::from_number(n).unwrap();
            assert_eq!(level.number(), n);
            assert_eq!(n.to_string().parse::<Level>().unwrap(), level);
            assert_eq!(level.name().parse::<Level>().unwrap(), level);
        }
        assert!(Level::Guest < Level::Operator && Level::Operator < Level::Admin);
        assert_eq!(Level::from_number(3), None);
        assert!("3".parse::<Level>().is_err());
        assert!(!Level::Guest.may_hold_token());
        assert!(Level::Operator.may_hold_token());
    }
}
