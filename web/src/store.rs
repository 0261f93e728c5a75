//! The web tier's storage: users, sessions, bookings and the audit log in one SQLite file.
//!
//! - **users**: name, level (0 to 2), an argon2id hash in PHC string form (salt and cost
//!   parameters inside it), creation time. There is no default user and no default password.
//! - **sessions**: the BLAKE3 digest of each session id (the id itself is only in the user's
//!   cookie), its user, when it began and when and why it ended. Sessions do not survive a
//!   restart of the service: [`Store::end_open_sessions`] closes the ones left open.
//! - **bookings**: the slots, by number.
//! - **audit**: one row per event (time, user, kind, detail), append only.
//!
//! Times are milliseconds since the Unix epoch, as in [`ncs_web_core::Time`].

use std::path::Path;

use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use ncs_web_core::{Booking, BookingId, Level, Time};
use rusqlite::{Connection, OptionalExtension, params};

/// Something the store could not do.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite failed.
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// A user of that name exists.
    #[error("user {0:?} exists already")]
    UserExists(String),
    /// A user name that is empty, too long or has characters other than letters, digits, `.`,
    /// `_` and `-`.
    #[error("user name {0:?}: expected 1 to 64 letters, digits, '.', '_' or '-'")]
    BadName(String),
    /// A password shorter than [`MIN_PASSWORD_LEN`].
    #[error("the password has {0} characters: expected at least {MIN_PASSWORD_LEN}")]
    ShortPassword(usize),
    /// Hashing failed (the operating system gave no entropy, or argon2 refused).
    #[error("password hashing: {0}")]
    Hash(String),
    /// A row that does not decode (a level out of range).
    #[error("corrupt row in {table}: {detail}")]
    Corrupt {
        /// The table.
        table: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// Shortest password accepted.
pub const MIN_PASSWORD_LEN: usize = 8;

/// One audit row.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct AuditRow {
    /// Its number, in order of writing.
    pub id: i64,
    /// When, in milliseconds since the Unix epoch.
    pub at: i64,
    /// Who.
    pub user: String,
    /// What, as a short fixed name (`login-failed`, `token-granted`, ...).
    pub kind: String,
    /// The details.
    pub detail: String,
}

/// A user's name and level.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct User {
    /// The name.
    pub name: String,
    /// The level.
    pub level: Level,
}

/// The SQLite store.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS users (
    name TEXT PRIMARY KEY,
    level INTEGER NOT NULL CHECK (level BETWEEN 0 AND 2),
    hash TEXT NOT NULL,
    created_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS sessions (
    digest TEXT PRIMARY KEY,
    user TEXT NOT NULL,
    started_ms INTEGER NOT NULL,
    ended_ms INTEGER,
    end_reason TEXT
);
CREATE TABLE IF NOT EXISTS bookings (
    id INTEGER PRIMARY KEY,
    user TEXT NOT NULL,
    start_ms INTEGER NOT NULL,
    end_ms INTEGER NOT NULL,
    created_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at_ms INTEGER NOT NULL,
    user TEXT NOT NULL,
    kind TEXT NOT NULL,
    detail TEXT NOT NULL
);
";

impl Store {
    /// Opens (creating if needed) the store at `path`.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        Store::init(Connection::open(path)?)
    }

    /// A store in memory (tests).
    pub fn open_in_memory() -> Result<Store, StoreError> {
        Store::init(Connection::open_in_memory()?)
    }

    fn init(conn: Connection) -> Result<Store, StoreError> {
        // WAL: readers (an administrator's audit view) do not block the writer.
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.execute_batch(SCHEMA)?;
        Ok(Store { conn })
    }

    // ---- users ----

    /// Adds `name` at `level` with `password` (hashed with argon2id and a fresh salt).
    pub fn add_user(
        &self,
        name: &str,
        level: Level,
        password: &str,
        now: Time,
    ) -> Result<(), StoreError> {
        check_name(name)?;
        let chars = password.chars().count();
        if chars < MIN_PASSWORD_LEN {
            return Err(StoreError::ShortPassword(chars));
        }
        let hash = hash_password(password)?;
        let inserted = self.conn.execute(
            "INSERT OR IGNORE INTO users (name, level, hash, created_ms) VALUES (?1, ?2, ?3, ?4)",
            params![name, level.number(), hash, now.millis()],
        )?;
        if inserted == 0 {
            return Err(StoreError::UserExists(name.to_string()));
        }
        Ok(())
    }

    /// The user `name` and its password hash.
    pub fn user_hash(&self, name: &str) -> Result<Option<(User, String)>, StoreError> {
        let row = self
            .conn
            .query_row(
                "SELECT level, hash FROM users WHERE name = ?1",
                params![name],
                |row| Ok((row.get::<_, u8>(0)?, row.get::<_, String>(1)?)),
            )
            .optional()?;
        row.map(|(level, hash)| {
            Ok((
                User {
                    name: name.to_string(),
                    level: level_of(level, "users")?,
                },
                hash,
            ))
        })
        .transpose()
    }

    /// The user `name` if `password` is its password. Unknown users cost the same hashing
    /// time as known ones.
    pub fn verify_user(&self, name: &str, password: &str) -> Result<Option<User>, StoreError> {
        let found = self.user_hash(name)?;
        let hash = found.as_ref().map_or(DUMMY_HASH, |(_, hash)| hash.as_str());
        let ok = verify_password(password, hash);
        Ok(found.filter(|_| ok).map(|(user, _)| user))
    }

    /// Every user, by name.
    pub fn users(&self) -> Result<Vec<User>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT name, level FROM users ORDER BY name")?;
        let rows = stmt.query_map([], |row| {
            Ok((row.get::<_, String>(0)?, row.get::<_, u8>(1)?))
        })?;
        let mut users = Vec::new();
        for row in rows {
            let (name, level) = row?;
            users.push(User {
                name,
                level: level_of(level, "users")?,
            });
        }
        Ok(users)
    }

    // ---- sessions ----

    /// Records the start of the session whose id has digest `digest`.
    pub fn session_started(&self, digest: &str, user: &str, now: Time) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO sessions (digest, user, started_ms) VALUES (?1, ?2, ?3)",
            params![digest, user, now.millis()],
        )?;
        Ok(())
    }

    /// Records the end of a session.
    pub fn session_ended(&self, digest: &str, now: Time, reason: &str) -> Result<(), StoreError> {
        self.conn.execute(
            "UPDATE sessions SET ended_ms = ?2, end_reason = ?3 WHERE digest = ?1 AND ended_ms IS NULL",
            params![digest, now.millis(), reason],
        )?;
        Ok(())
    }

    /// Closes the sessions a previous run of the service left open; returns how many.
    pub fn end_open_sessions(&self, now: Time, reason: &str) -> Result<usize, StoreError> {
        Ok(self.conn.execute(
            "UPDATE sessions SET ended_ms = ?1, end_reason = ?2 WHERE ended_ms IS NULL",
            params![now.millis(), reason],
        )?)
    }

    /// The sessions still open (digest and user).
    pub fn open_sessions(&self) -> Result<Vec<(String, String)>, StoreError> {
        let mut stmt = self.conn.prepare(
            "SELECT digest, user FROM sessions WHERE ended_ms IS NULL ORDER BY started_ms",
        )?;
        let rows = stmt.query_map([], |row| Ok((row.get(0)?, row.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    // ---- bookings ----

    /// Stores a booking the supervisor accepted.
    pub fn add_booking(&self, booking: &Booking, now: Time) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO bookings (id, user, start_ms, end_ms, created_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                booking.id.0 as i64,
                booking.user,
                booking.start.millis(),
                booking.end.millis(),
                now.millis()
            ],
        )?;
        Ok(())
    }

    /// Deletes a cancelled booking.
    pub fn remove_booking(&self, id: BookingId) -> Result<(), StoreError> {
        self.conn
            .execute("DELETE FROM bookings WHERE id = ?1", params![id.0 as i64])?;
        Ok(())
    }

    /// Every booking, by start.
    pub fn bookings(&self) -> Result<Vec<Booking>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT id, user, start_ms, end_ms FROM bookings ORDER BY start_ms")?;
        let rows = stmt.query_map([], |row| {
            Ok(Booking {
                id: BookingId(row.get::<_, i64>(0)?.max(0) as u64),
                user: row.get(1)?,
                start: Time::from_millis(row.get(2)?),
                end: Time::from_millis(row.get(3)?),
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    // ---- audit ----

    /// Appends one audit row.
    pub fn audit(&self, at: Time, user: &str, kind: &str, detail: &str) -> Result<(), StoreError> {
        self.conn.execute(
            "INSERT INTO audit (at_ms, user, kind, detail) VALUES (?1, ?2, ?3, ?4)",
            params![at.millis(), user, kind, detail],
        )?;
        Ok(())
    }

    /// The newest `limit` audit rows with a number above `after`, oldest first.
    pub fn audit_rows(&self, after: i64, limit: u32) -> Result<Vec<AuditRow>, StoreError> {
        let mut stmt = self.conn.prepare(
            "SELECT id, at_ms, user, kind, detail FROM
               (SELECT * FROM audit WHERE id > ?1 ORDER BY id DESC LIMIT ?2)
             ORDER BY id",
        )?;
        let rows = stmt.query_map(params![after, limit], |row| {
            Ok(AuditRow {
                id: row.get(0)?,
                at: row.get(1)?,
                user: row.get(2)?,
                kind: row.get(3)?,
                detail: row.get(4)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }
}

/// A valid argon2id hash of a random password, verified against when the user is unknown so
/// that a wrong name takes as long as a wrong password.
pub const DUMMY_HASH: &str = "$argon2id$v=19$m=19456,t=2,p=1$c29tZXNhbHRzb21lc2FsdA$Bw5Rj2C0g7mW8a0d7B9Jc4mHqAGr3kH7m8R2d1sKc9Q";

fn check_name(name: &str) -> Result<(), StoreError> {
    let ok = (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(StoreError::BadName(name.to_string()))
    }
}

fn level_of(n: u8, table: &'static str) -> Result<Level, StoreError> {
    Level::from_number(n).ok_or_else(|| StoreError::Corrupt {
        table,
        detail: format!("level {n}"),
    })
}

/// An argon2id hash (the crate's default parameters: 19 MiB, 2 passes, 1 lane) of
/// `password` with a 16-byte salt from the operating system, in PHC string form.
pub fn hash_password(password: &str) -> Result<String, StoreError> {
    let mut salt = [0u8; 16];
    getrandom::fill(&mut salt).map_err(|e| StoreError::Hash(e.to_string()))?;
    let salt = SaltString::encode_b64(&salt).map_err(|e| StoreError::Hash(e.to_string()))?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|hash| hash.to_string())
        .map_err(|e| StoreError::Hash(e.to_string()))
}

/// Whether `password` matches the PHC string `hash` (false for a malformed hash).
pub fn verify_password(password: &str, hash: &str) -> bool {
    PasswordHash::new(hash).is_ok_and(|parsed| {
        Argon2::default()
            .verify_password(password.as_bytes(), &parsed)
            .is_ok()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: i64) -> Time {
        Time::from_millis(ms)
    }

    #[test]
    fn a_user_logs_in_with_its_password_only_and_the_hash_is_argon2id() {
        let store = Store::open_in_memory().unwrap();
        store
            .add_user("ann", Level::Operator, "correct horse", t(0))
            .unwrap();
        assert_eq!(
            store.verify_user("ann", "correct horse").unwrap(),
            Some(User {
                name: "ann".into(),
                level: Level::Operator
            })
        );
        assert_eq!(store.verify_user("ann", "correct hors").unwrap(), None);
        assert_eq!(store.verify_user("bob", "correct horse").unwrap(), None);
        let (_, hash) = store.user_hash("ann").unwrap().unwrap();
        assert!(hash.starts_with("$argon2id$v=19$"), "{hash}");
        assert!(!hash.contains("correct"), "{hash}");
    }

    #[test]
    fn two_users_with_one_password_get_different_hashes() {
        let store = Store::open_in_memory().unwrap();
        store
            .add_user("ann", Level::Operator, "same password", t(0))
            .unwrap();
        store
            .add_user("bob", Level::Admin, "same password", t(0))
            .unwrap();
        let (_, a) = store.user_hash("ann").unwrap().unwrap();
        let (_, b) = store.user_hash("bob").unwrap().unwrap();
        assert_ne!(a, b, "fresh salt per user");
    }

    #[test]
    fn duplicate_names_bad_names_and_short_passwords_are_refused() {
        let store = Store::open_in_memory().unwrap();
        store
            .add_user("ann", Level::Guest, "long enough", t(0))
            .unwrap();
        assert!(matches!(
            store.add_user("ann", Level::Admin, "long enough", t(0)),
            Err(StoreError::UserExists(_))
        ));
        for bad in ["", "has space", "semi;colon", &"x".repeat(65)] {
            assert!(
                matches!(
                    store.add_user(bad, Level::Guest, "long enough", t(0)),
                    Err(StoreError::BadName(_))
                ),
                "{bad:?}"
            );
        }
        assert!(matches!(
            store.add_user("bob", Level::Guest, "short", t(0)),
            Err(StoreError::ShortPassword(5))
        ));
        let names: Vec<String> = store.users().unwrap().into_iter().map(|u| u.name).collect();
        assert_eq!(names, vec!["ann"]);
        // The level stays the first one's.
        assert_eq!(store.users().unwrap()[0].level, Level::Guest);
    }

    #[test]
    fn the_dummy_hash_parses_and_matches_nothing_likely() {
        assert!(PasswordHash::new(DUMMY_HASH).is_ok());
        assert!(!verify_password("", DUMMY_HASH));
        assert!(!verify_password("password", DUMMY_HASH));
        assert!(!verify_password("x", "not a hash"));
    }

    #[test]
    fn everything_survives_reopening_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("web.sqlite");
        {
            let store = Store::open(&path).unwrap();
            store
                .add_user("ann", Level::Admin, "long enough", t(0))
                .unwrap();
            store.session_started("d1", "ann", t(1)).unwrap();
            store.session_started("d2", "ann", t(2)).unwrap();
            store.session_ended("d1", t(3), "logout").unwrap();
            store
                .add_booking(
                    &Booking {
                        id: BookingId(4),
                        user: "ann".into(),
                        start: t(100),
                        end: t(200),
                    },
                    t(5),
                )
                .unwrap();
            store.audit(t(6), "ann", "connected", "level 2").unwrap();
        }
        let store = Store::open(&path).unwrap();
        assert!(store.verify_user("ann", "long enough").unwrap().is_some());
        assert_eq!(
            store.open_sessions().unwrap(),
            vec![("d2".to_string(), "ann".to_string())]
        );
        assert_eq!(store.end_open_sessions(t(7), "restart").unwrap(), 1);
        assert!(store.open_sessions().unwrap().is_empty());
        assert_eq!(
            store.bookings().unwrap(),
            vec![Booking {
                id: BookingId(4),
                user: "ann".into(),
                start: t(100),
                end: t(200),
            }]
        );
        assert_eq!(
            store.audit_rows(0, 10).unwrap(),
            vec![AuditRow {
                id: 1,
                at: 6,
                user: "ann".into(),
                kind: "connected".into(),
                detail: "level 2".into(),
            }]
        );
    }

    #[test]
    fn audit_rows_page_by_number_and_keep_the_newest() {
        let store = Store::open_in_memory().unwrap();
        for i in 0..10 {
            store.audit(t(i), "ann", "k", &i.to_string()).unwrap();
        }
        let ids: Vec<i64> = store
            .audit_rows(0, 3)
            .unwrap()
            .iter()
            .map(|r| r.id)
            .collect();
        assert_eq!(ids, vec![8, 9, 10]);
        let ids: Vec<i64> = store
            .audit_rows(8, 100)
            .unwrap()
            .iter()
            .map(|r| r.id)
            .collect();
        assert_eq!(ids, vec![9, 10]);
    }

    #[test]
    fn a_corrupt_level_is_an_error_not_a_panic() {
        let store = Store::open_in_memory().unwrap();
        store
            .add_user("ann", Level::Guest, "long enough", t(0))
            .unwrap();
        // The CHECK constraint keeps levels in range; drop it to simulate a foreign writer.
        store.conn.execute_batch(
            "CREATE TABLE u2 AS SELECT * FROM users; DROP TABLE users; ALTER TABLE u2 RENAME TO users;
             UPDATE users SET level = 7;",
        ).unwrap();
        assert!(matches!(store.users(), Err(StoreError::Corrupt { .. })));
    }
}
