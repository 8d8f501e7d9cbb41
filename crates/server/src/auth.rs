//! Bearer tokens: kept as SHA-256 digests, compared in constant time, two roles.

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

/// What a token may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Submit, read, cancel studies.
    User,
    /// Register, claim, heartbeat, complete, fail; read and store rotor tables.
    Worker,
    /// Read `/metrics` (when metrics tokens are configured; else `/metrics` needs none).
    Metrics,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::User => "user",
            Role::Worker => "worker",
            Role::Metrics => "metrics",
        }
    }
}

/// The known tokens' digests by role.
#[derive(Clone)]
pub struct Tokens {
    user: Vec<[u8; 32]>,
    worker: Vec<[u8; 32]>,
    metrics: Vec<[u8; 32]>,
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Tokens {{ user: {}, worker: {}, metrics: {} }}",
            self.user.len(),
            self.worker.len(),
            self.metrics.len()
        )
    }
}

/// SHA-256 of a token.
pub fn hash_token(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

/// A digest written as 64 hex digits.
pub(crate) fn parse_hash(hex: &str) -> Result<[u8; 32], String> {
    let hex = hex.trim();
    if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "must be 64 hex digits (a SHA-256), got {} characters",
            hex.len()
        ));
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

impl Tokens {
    pub fn new(user: Vec<[u8; 32]>, worker: Vec<[u8; 32]>) -> Tokens {
        Tokens {
            user,
            worker,
            metrics: Vec::new(),
        }
    }

    /// These tokens, and `/metrics` readable only with one of `metrics` (none: by anyone).
    pub fn with_metrics(mut self, metrics: Vec<[u8; 32]>) -> Tokens {
        self.metrics = metrics;
        self
    }

    /// Whether `/metrics` needs a metrics token.
    pub fn metrics_need_token(&self) -> bool {
        !self.metrics.is_empty()
    }

    /// The role of `token`, if it is known. Every stored digest is compared, in constant time,
    /// whatever matches, so the time taken says nothing about which digest (if any) matched.
    pub fn role_of(&self, token: &str) -> Option<Role> {
        let h = hash_token(token);
        let any = |list: &[[u8; 32]]| {
            let mut hit = subtle::Choice::from(0);
            for d in list {
                hit |= d.ct_eq(&h);
            }
            bool::from(hit)
        };
        let (user, worker, metrics) = (any(&self.user), any(&self.worker), any(&self.metrics));
        if user {
            Some(Role::User)
        } else if worker {
            Some(Role::Worker)
        } else if metrics {
            Some(Role::Metrics)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_come_from_the_digests_and_hex_is_checked() {
        let t = Tokens::new(
            vec![hash_token("user-token-0123456789")],
            vec![
                parse_hash(&"ab".repeat(32)).unwrap(),
                hash_token("worker-token-0123456789"),
            ],
        );
        assert_eq!(t.role_of("user-token-0123456789"), Some(Role::User));
        assert_eq!(t.role_of("worker-token-0123456789"), Some(Role::Worker));
        assert_eq!(t.role_of("worker-token-012345678"), None);
        assert!(!t.metrics_need_token());
        let t = t.with_metrics(vec![hash_token("metrics-token-0123456789")]);
        assert_eq!(t.role_of("metrics-token-0123456789"), Some(Role::Metrics));
        assert_eq!(t.role_of("user-token-0123456789"), Some(Role::User));
        assert!(t.metrics_need_token());
        assert_eq!(t.role_of(""), None);
        // sha256("abc"), the FIPS 180-2 example.
        assert_eq!(
            hash_token("abc"),
            parse_hash("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad").unwrap()
        );
        assert!(parse_hash("xyz").is_err());
        assert!(parse_hash(&"g".repeat(64)).is_err());
    }
}
