//! Bearer-token authentication: tokens are kept only as SHA-256 hashes and a presented token is
//! compared against every stored hash in constant time.

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

/// The accepted tokens, hashed.
#[derive(Clone)]
pub struct TokenSet {
    hashes: Vec<[u8; 32]>,
}

impl std::fmt::Debug for TokenSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "TokenSet({} tokens)", self.hashes.len())
    }
}

/// Shortest accepted token, in bytes: anything shorter is guessable.
pub const MIN_TOKEN_LEN: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("token {index} is {len} bytes; at least {MIN_TOKEN_LEN} are required")]
    TooShort { index: usize, len: usize },
    #[error("no token configured: the teaching API would be open to anyone")]
    None,
}

pub fn hash_token(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

impl TokenSet {
    /// From plain tokens (e.g. read from a configuration file); they are hashed at once.
    pub fn from_tokens<S: AsRef<str>>(tokens: &[S]) -> Result<Self, TokenError> {
        if tokens.is_empty() {
            return Err(TokenError::None);
        }
        let mut hashes = Vec::new();
        for (index, t) in tokens.iter().enumerate() {
            let t = t.as_ref();
            if t.len() < MIN_TOKEN_LEN {
                return Err(TokenError::TooShort {
                    index,
                    len: t.len(),
                });
            }
            hashes.push(hash_token(t));
        }
        Ok(Self { hashes })
    }

    /// From hashes stored elsewhere (32-byte SHA-256 digests).
    pub fn from_hashes(hashes: Vec<[u8; 32]>) -> Result<Self, TokenError> {
        if hashes.is_empty() {
            return Err(TokenError::None);
        }
        Ok(Self { hashes })
    }

    /// Whether `token` is one of the configured tokens. Every stored hash is compared, each in
    /// constant time, so the answer's timing says nothing about which bytes matched.
    pub fn accepts(&self, token: &str) -> bool {
        let h = hash_token(token);
        let mut ok = subtle::Choice::from(0u8);
        for stored in &self.hashes {
            ok |= stored.ct_eq(&h);
        }
        ok.into()
    }

    /// Checks an `Authorization` header value of the form `Bearer TOKEN`.
    pub fn accepts_header(&self, value: Option<&str>) -> bool {
        match value.and_then(|v| v.strip_prefix("Bearer ")) {
            Some(token) => self.accepts(token.trim()),
            None => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_only_configured_tokens() {
        let set = TokenSet::from_tokens(&["correct-horse-battery", "second-token-0123"]).unwrap();
        assert!(set.accepts("correct-horse-battery"));
        assert!(set.accepts("second-token-0123"));
        assert!(!set.accepts("correct-horse-batterx"));
        assert!(set.accepts_header(Some("Bearer second-token-0123")));
        assert!(!set.accepts_header(Some("second-token-0123")));
        assert!(!set.accepts_header(None));
        assert!(TokenSet::from_tokens(&["short"]).is_err());
        assert!(TokenSet::from_tokens::<&str>(&[]).is_err());
    }
}
