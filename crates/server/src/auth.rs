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

/// Who a user token is: its name (the owner of the studies it submits) and whether it may
/// see and cancel every study.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct User {
    pub name: std::sync::Arc<str>,
    pub admin: bool,
}

impl User {
    /// Whether this user may see (and cancel) a study owned by `owner` (`None`: a study from
    /// before owners were recorded, an admin's only).
    pub fn may_see(&self, owner: Option<&str>) -> bool {
        flyby_api::may_see(&self.name, self.admin, owner)
    }
}

/// What a recognised token is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Identity {
    User(User),
    Worker,
    Metrics,
}

impl Identity {
    pub fn role(&self) -> Role {
        match self {
            Identity::User(_) => Role::User,
            Identity::Worker => Role::Worker,
            Identity::Metrics => Role::Metrics,
        }
    }
}

/// The name of the user tokens configured without one (`FLYBY_USER_TOKEN`, `auth.user_tokens`,
/// `auth.user_token_sha256`): they are admins, so a single-tenant server sees every study, also
/// those stored before studies had owners.
pub(crate) const UNNAMED_USER: &str = "admin";

/// Whether `name` may name a user: 1..=64 characters of `A-Z a-z 0-9 . _ -`, and not `local`
/// (the owner of studies the CLI runs on its own database).
pub(crate) fn check_user_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > 64 {
        return Err(format!(
            "must have 1..=64 characters (has {})",
            name.chars().count()
        ));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Err(format!(
            "may hold only A-Z, a-z, 0-9, '.', '_' and '-' (has {:?})",
            c
        ));
    }
    if name == "local" {
        return Err("`local` is the owner of the CLI's own studies; choose another name".into());
    }
    Ok(())
}

/// The known tokens' digests by role; a user token's with its name.
#[derive(Clone)]
pub struct Tokens {
    user: Vec<([u8; 32], User)>,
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

/// `N` bytes from the operating system's random source. Secrets (and the choices an
/// attacker must not predict) are the one random choice that is not seeded: a seed would
/// make them guessable.
pub(crate) fn os_random<const N: usize>() -> Result<[u8; N], String> {
    use rand::TryRngCore;
    let mut bytes = [0u8; N];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| format!("the operating system's random source failed: {e}"))?;
    Ok(bytes)
}

/// A fresh lease token: 256 bits from [`os_random`], as 64 lowercase hex digits.
pub(crate) fn lease_token() -> Result<String, String> {
    Ok(os_random::<32>()?.iter().map(|b| format!("{b:02x}")).collect())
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
    /// Unnamed user tokens (admins named [`UNNAMED_USER`]) and worker tokens.
    pub fn new(user: Vec<[u8; 32]>, worker: Vec<[u8; 32]>) -> Tokens {
        let admin = User {
            name: UNNAMED_USER.into(),
            admin: true,
        };
        Tokens {
            user: user.into_iter().map(|d| (d, admin.clone())).collect(),
            worker,
            metrics: Vec::new(),
        }
    }

    /// These tokens and a named user's.
    pub fn with_user(mut self, digest: [u8; 32], user: User) -> Tokens {
        self.user.push((digest, user));
        self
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

    /// Whether any user token is known (the server refuses to run without one).
    pub fn has_users(&self) -> bool {
        !self.user.is_empty()
    }

    /// The role of `token`, if it is known.
    pub fn role_of(&self, token: &str) -> Option<Role> {
        self.identify(token).map(|i| i.role())
    }

    /// Who `token` is, if it is known. Every stored digest is compared, in constant time,
    /// whatever matches, so the time taken says nothing about which digest (if any) matched.
    pub fn identify(&self, token: &str) -> Option<Identity> {
        let h = hash_token(token);
        let any = |list: &[[u8; 32]]| {
            let mut hit = subtle::Choice::from(0);
            for d in list {
                hit |= d.ct_eq(&h);
            }
            bool::from(hit)
        };
        // Every user digest is compared (no early exit); the first match names the user.
        let mut found: Option<&User> = None;
        for (d, u) in &self.user {
            if bool::from(d.ct_eq(&h)) && found.is_none() {
                found = Some(u);
            }
        }
        let (worker, metrics) = (any(&self.worker), any(&self.metrics));
        if let Some(u) = found {
            Some(Identity::User(u.clone()))
        } else if worker {
            Some(Identity::Worker)
        } else if metrics {
            Some(Identity::Metrics)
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

    #[test]
    fn a_named_user_sees_its_own_studies_and_an_admin_every_one() {
        let alice = User {
            name: "alice".into(),
            admin: false,
        };
        let t = Tokens::new(vec![hash_token("legacy-user-token-0123")], vec![])
            .with_user(hash_token("alice-token-0123456789"), alice.clone());
        assert_eq!(
            t.identify("alice-token-0123456789"),
            Some(Identity::User(alice.clone()))
        );
        let Some(Identity::User(legacy)) = t.identify("legacy-user-token-0123") else {
            panic!("the unnamed token is a user");
        };
        assert_eq!((&*legacy.name, legacy.admin), (UNNAMED_USER, true));
        assert!(alice.may_see(Some("alice")));
        assert!(!alice.may_see(Some("bob")));
        assert!(!alice.may_see(None));
        assert!(legacy.may_see(Some("bob")) && legacy.may_see(None));
    }
}
