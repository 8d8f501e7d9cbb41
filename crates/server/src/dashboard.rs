//! The dashboard's hooks in the server: the API's tokens log in (user tokens only), and the
//! forms submit and cancel the API's way (`routes::create_study`, `routes::cancel_for`).

use std::collections::HashMap;
use std::sync::Arc;

use flyby_api::ApiError;
use flyby_dashboard::{Access, BoxFuture, LoginRefused, Viewer};

use crate::auth::{Identity, User};
use crate::state::AppState;

pub(crate) struct ServerAccess(pub Arc<AppState>);

fn user_of(v: &Viewer) -> User {
    User {
        name: v.name.as_str().into(),
        admin: v.admin,
    }
}

impl Access for ServerAccess {
    fn identify(&self, token: &str) -> Result<Viewer, LoginRefused> {
        match self.0.config.tokens.identify(token) {
            Some(Identity::User(u)) => Ok(Viewer {
                name: u.name.to_string(),
                admin: u.admin,
            }),
            Some(Identity::Worker) => Err(LoginRefused::Role("worker")),
            Some(Identity::Metrics) => Err(LoginRefused::Role("metrics")),
            None => Err(LoginRefused::Unknown),
        }
    }

    fn read_only(&self) -> bool {
        false
    }

    fn submit<'a>(&'a self, viewer: &'a Viewer, text: String) -> BoxFuture<'a, Result<i64, ApiError>> {
        Box::pin(async move {
            crate::routes::create_study(&self.0, &user_of(viewer), text)
                .await
                .map(|(id, _)| id)
                .map_err(|e| e.0)
        })
    }

    fn cancel<'a>(&'a self, viewer: &'a Viewer, id: i64) -> BoxFuture<'a, Result<(), ApiError>> {
        Box::pin(async move {
            crate::routes::cancel_for(&self.0, &user_of(viewer), id)
                .await
                .map(|_| ())
                .map_err(|e| e.0)
        })
    }

    fn workers_seen(&self) -> HashMap<i64, i64> {
        self.0.workers_last_seen()
    }

    /// Alive: a request within two lease periods (a training worker heartbeats thrice a
    /// period; an idle one long-polls for claims).
    fn alive_within_ms(&self) -> i64 {
        2 * self.0.config.lease_ms as i64
    }
}
