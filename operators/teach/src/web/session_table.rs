//! The click sessions of several teachers at once: one per (token, session id), bounded in
//! number, dropped after a while unused. Each session has its own lock, so one teacher's
//! segmentation (tens of milliseconds) holds neither the other teachers nor the camera frames.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::auth::hash_token;

/// The request header that names a session (the page makes a random id per browser tab).
pub const SESSION_HEADER: &str = "x-gasflow-session";

/// How many sessions may exist and how long an unused one is kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionLimits {
    /// Default 16: a few teachers with a few tabs each; each session holds one frame's
    /// segmentation index (about 10 MB at 640 x 480).
    pub max_sessions: usize,
    /// Seconds unused after which a session is dropped. Default 900 (15 minutes).
    pub idle_seconds: u64,
    /// Sessions one token may hold. Default 4: a new one beyond drops that token's least
    /// recently used session, so one token can never fill the table for the others.
    pub max_per_token: usize,
}

impl Default for SessionLimits {
    fn default() -> Self {
        Self {
            max_sessions: 16,
            idle_seconds: 900,
            max_per_token: 4,
        }
    }
}

impl SessionLimits {
    pub fn idle(&self) -> Duration {
        Duration::from_secs(self.idle_seconds)
    }
}

/// Who a session belongs to: the SHA-256 of the bearer token and the id the client sent (empty
/// without the header: one default session per token). A session id seen with another token is
/// another session, so an id that leaks is of no use without its token.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct SessionKey {
    token: [u8; 32],
    id: String,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "session id {0:?} is invalid: the {SESSION_HEADER} header takes 1 to 64 letters, digits, '_' or '-'"
)]
pub struct BadSessionId(pub String);

impl SessionKey {
    /// From the bearer token and the session header's value, if any.
    pub fn new(token: &str, id: Option<&str>) -> Result<Self, BadSessionId> {
        // Without the header: the token's default session. Given but empty is a client bug
        // worth reporting.
        let id = match id {
            None => "",
            Some(id) => {
                let ok = (1..=64).contains(&id.len())
                    && id
                        .bytes()
                        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
                if !ok {
                    return Err(BadSessionId(id.chars().take(80).collect()));
                }
                id
            }
        };
        Ok(Self {
            token: hash_token(token),
            id: id.to_string(),
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }
}

/// No room for another session.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum TableFull {
    #[error(
        "{max} teaching sessions are open (the most allowed): one is freed after {idle_seconds} s unused"
    )]
    Table { max: usize, idle_seconds: u64 },
    #[error(
        "this token's {max} teaching sessions (the most one token may hold) are all answering a request right now: try again in a moment"
    )]
    Token { max: usize },
}

/// A session's value; `None` until it started on a frame.
pub type SessionCell<T> = Arc<Mutex<Option<T>>>;

struct Entry<T> {
    cell: SessionCell<T>,
    last_used: Instant,
}

/// Sessions by key.
pub struct SessionTable<T> {
    limits: SessionLimits,
    entries: HashMap<SessionKey, Entry<T>>,
}

impl<T> SessionTable<T> {
    pub fn new(limits: SessionLimits) -> Self {
        Self {
            limits,
            entries: HashMap::new(),
        }
    }

    pub fn limits(&self) -> SessionLimits {
        self.limits
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The session of `key`, created (empty) if there is none; marks it used at `now`. Expired
    /// sessions are dropped first; a token at [`SessionLimits::max_per_token`] loses its least
    /// recently used idle session; refused when [`SessionLimits::max_sessions`] remain.
    pub fn get_or_create(
        &mut self,
        key: &SessionKey,
        now: Instant,
    ) -> Result<SessionCell<T>, TableFull> {
        self.expire(now);
        if let Some(e) = self.entries.get_mut(key) {
            e.last_used = now;
            return Ok(e.cell.clone());
        }
        let mine = || self.entries.iter().filter(|(k, _)| k.token == key.token);
        if mine().count() >= self.limits.max_per_token {
            let oldest = mine()
                .filter(|(_, e)| Arc::strong_count(&e.cell) == 1)
                .min_by_key(|(_, e)| e.last_used)
                .map(|(k, _)| k.clone());
            let Some(oldest) = oldest else {
                return Err(TableFull::Token {
                    max: self.limits.max_per_token,
                });
            };
            self.entries.remove(&oldest);
        }
        if self.entries.len() >= self.limits.max_sessions {
            return Err(TableFull::Table {
                max: self.limits.max_sessions,
                idle_seconds: self.limits.idle_seconds,
            });
        }
        let cell = Arc::new(Mutex::new(None));
        self.entries.insert(
            key.clone(),
            Entry {
                cell: cell.clone(),
                last_used: now,
            },
        );
        Ok(cell)
    }

    /// Drops the sessions unused for longer than the idle limit, except one a request is
    /// working on right now.
    pub fn expire(&mut self, now: Instant) {
        let idle = self.limits.idle();
        self.entries.retain(|_, e| {
            now.saturating_duration_since(e.last_used) < idle || Arc::strong_count(&e.cell) > 1
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "session-token-0123456789";

    #[test]
    fn keys_separate_ids_and_tokens_and_refuse_bad_ids() {
        let a = SessionKey::new(TOKEN, Some("tab-1")).unwrap();
        assert_eq!(a.id(), "tab-1");
        assert_ne!(a, SessionKey::new(TOKEN, Some("tab-2")).unwrap());
        assert_ne!(
            a,
            SessionKey::new("other-token-0123456789", Some("tab-1")).unwrap()
        );
        assert_eq!(SessionKey::new(TOKEN, None).unwrap().id(), "");
        assert!(SessionKey::new(TOKEN, Some("../x")).is_err());
        assert!(SessionKey::new(TOKEN, Some("")).is_err());
        assert!(SessionKey::new(TOKEN, Some(&"a".repeat(65))).is_err());
    }

    #[test]
    fn bounded_and_expiring() {
        let limits = SessionLimits {
            max_sessions: 2,
            idle_seconds: 60,
            max_per_token: 4,
        };
        let mut table = SessionTable::<u32>::new(limits);
        let t0 = Instant::now();
        let key = |id: &str| SessionKey::new(TOKEN, Some(id)).unwrap();
        let a = table.get_or_create(&key("a"), t0).unwrap();
        *a.lock().unwrap() = Some(7);
        drop(a);
        table.get_or_create(&key("b"), t0).unwrap();
        // Full: a third is refused, the existing ones are found again with their state.
        let full = table.get_or_create(&key("c"), t0).unwrap_err();
        assert!(matches!(full, TableFull::Table { max: 2, .. }), "{full:?}");
        assert!(full.to_string().contains("60 s"), "{full}");
        let a = table
            .get_or_create(&key("a"), t0 + Duration::from_secs(30))
            .unwrap();
        assert_eq!(*a.lock().unwrap(), Some(7));
        // b unused for 61 s expires; a (used at 30 s, and held now) stays.
        let later = t0 + Duration::from_secs(95);
        table.get_or_create(&key("c"), later).unwrap();
        assert_eq!(table.len(), 2);
        drop(a);
        table.expire(later + Duration::from_secs(61));
        assert!(table.is_empty());
    }

    #[test]
    fn one_token_cannot_fill_the_table() {
        let limits = SessionLimits {
            max_sessions: 4,
            idle_seconds: 60,
            max_per_token: 2,
        };
        let mut table = SessionTable::<u32>::new(limits);
        let t0 = Instant::now();
        let mine = |id: &str| SessionKey::new(TOKEN, Some(id)).unwrap();
        let at = |s: u64| t0 + Duration::from_secs(s);
        table.get_or_create(&mine("a"), at(0)).unwrap();
        table.get_or_create(&mine("b"), at(1)).unwrap();
        // A third tab of the same token drops its least recently used session (a).
        for (i, id) in ["c", "d", "e", "f", "g"].into_iter().enumerate() {
            table.get_or_create(&mine(id), at(2 + i as u64)).unwrap();
            assert_eq!(table.len(), 2);
        }
        assert!(!table.entries.contains_key(&mine("a")));
        // Another token still finds room.
        let other = SessionKey::new("other-token-0123456789", Some("a")).unwrap();
        table.get_or_create(&other, at(10)).unwrap();
        assert_eq!(table.len(), 3);
        // With both of its sessions answering a request, the token's third is refused.
        let held: Vec<_> = ["f", "g"]
            .map(|id| table.get_or_create(&mine(id), at(11)).unwrap())
            .into();
        let refused = table.get_or_create(&mine("h"), at(12)).unwrap_err();
        assert_eq!(refused, TableFull::Token { max: 2 });
        drop(held);
        table.get_or_create(&mine("h"), at(13)).unwrap();
    }
}
