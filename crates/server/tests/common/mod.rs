//! Shared helpers for the server's integration tests: the service in process (the router
//! flyby-server builds, over an in-memory store, driven with `tower::ServiceExt::oneshot`; no
//! listener, no port), a request helper, and a tiny study.
#![allow(dead_code)]

use axum::Router;
use axum::body::Body;
use axum::http::Request;
use flyby_server::{Config, LogFormat, Tokens, User, hash_token};
use flyby_store::Store;
use serde_json::Value;
use tower::ServiceExt;

pub(crate) const USER: &str = "user-token-for-tests-0001";
pub(crate) const WORKER: &str = "worker-token-for-tests-0001";
/// Named users (not admins); `USER` is an unnamed token, an admin.
pub(crate) const ALICE: &str = "alice-token-for-tests-0001";
pub(crate) const BOB: &str = "bob-token-for-tests-0001";

/// A study small enough to train in seconds: 6 candidates, 2 generations, 4,096 steps each.
pub(crate) const TINY: &str = r#"
name = "tiny-service"
[search]
population = 6
generations = 2
seed = 21
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 4096
envs = 32
eval_every = 2
[evaluation]
episodes = 12
seed = 5
# the tiny budgets here do not learn to fly: the mission constraint is off
success_min = 0.0
[[genome]]
name = "arm_length_m"
lower = 0.22
upper = 0.32
[[genome]]
name = "battery"
lower = 0
upper = 2
[[objective]]
name = "mean_return"
direction = "maximize"
[[objective]]
name = "hover_endurance_min"
direction = "maximize"
"#;

/// The server's defaults (as `Config::from_sources` gives them without a file), the test
/// tokens, and `max_body_bytes`.
pub(crate) fn config(max_body_bytes: u64) -> Config {
    Config {
        listen: "127.0.0.1:0".parse().unwrap(),
        db: ":memory:".into(),
        tokens: Tokens::new(vec![hash_token(USER)], vec![hash_token(WORKER)])
            .with_user(
                hash_token(ALICE),
                User {
                    name: "alice".into(),
                    admin: false,
                },
            )
            .with_user(
                hash_token(BOB),
                User {
                    name: "bob".into(),
                    admin: false,
                },
            ),
        lease_ms: 60_000,
        max_body_bytes,
        request_timeout_ms: 30_000,
        max_connections: 16_384,
        max_connections_per_ip: 2_048,
        header_read_timeout_ms: 30_000,
        max_db_bytes: None,
        tick_ms: 250,
        log_format: LogFormat::default(),
        tls: None,
    }
}

/// The service over a fresh in-memory store; its orchestrator stops when the app drops.
pub(crate) struct App {
    pub router: Router,
    _shutdown: tokio::sync::watch::Sender<bool>,
}

impl App {
    pub(crate) async fn new(max_body_bytes: u64) -> App {
        let store = Store::open_memory().await.unwrap();
        let (router, shutdown) = flyby_server::app(store, config(max_body_bytes));
        App {
            router,
            _shutdown: shutdown,
        }
    }

    /// `(status, JSON body or Null)` of one request.
    pub(crate) async fn call(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<(&str, Vec<u8>)>,
    ) -> (u16, Value) {
        let mut req = Request::builder().method(method).uri(path);
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        let req = match body {
            Some((ct, b)) => req.header("content-type", ct).body(Body::from(b)),
            None => req.body(Body::empty()),
        }
        .unwrap();
        let resp = self.router.clone().oneshot(req).await.unwrap();
        let status = resp.status().as_u16();
        let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
        (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
    }

    /// The text of `GET path` (no token); must answer 200.
    pub(crate) async fn text(&self, path: &str) -> String {
        let req = Request::builder()
            .method("GET")
            .uri(path)
            .body(Body::empty())
            .unwrap();
        let resp = self.router.clone().oneshot(req).await.unwrap();
        assert_eq!(resp.status().as_u16(), 200, "GET {path}");
        let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
        String::from_utf8(bytes.to_vec()).unwrap()
    }

    pub(crate) async fn get(&self, path: &str) -> Value {
        let (status, v) = self.call("GET", path, Some(USER), None).await;
        assert_eq!(status, 200, "GET {path}: {v}");
        v
    }

    pub(crate) async fn post_json(&self, path: &str, token: &str, body: &Value) -> (u16, Value) {
        self.call(
            "POST",
            path,
            Some(token),
            Some(("application/json", serde_json::to_vec(body).unwrap())),
        )
        .await
    }

    pub(crate) async fn submit(&self, toml_text: &str) -> i64 {
        self.submit_as(USER, toml_text).await
    }

    pub(crate) async fn submit_as(&self, token: &str, toml_text: &str) -> i64 {
        let (status, v) = self
            .call(
                "POST",
                "/v1/studies",
                Some(token),
                Some(("application/toml", toml_text.as_bytes().to_vec())),
            )
            .await;
        assert_eq!(status, 201, "{v}");
        v["id"].as_i64().unwrap()
    }
}
