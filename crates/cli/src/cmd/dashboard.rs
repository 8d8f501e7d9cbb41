//! `flyby dashboard`: the web dashboard of a local database, read-only.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;

use super::remote::DEFAULT_DB;

pub const LONG_ABOUT: &str = "\
Serve the web dashboard of a local database, read-only: studies, fronts, candidates, training \
curves. It prints the URL and a login token made for this run (256 bits; it logs in as an admin \
of the file), then serves until SIGTERM or SIGINT. It reads beside a running `flyby study run` \
(it takes no lock and never writes). For submitting and cancelling, `flyby serve` serves the same \
dashboard at / with the server's tokens.";

#[derive(clap::Args)]
pub struct DashboardArgs {
    /// SQLite database file (must exist)
    #[arg(long, default_value = DEFAULT_DB)]
    pub db: PathBuf,
    /// Address to listen on (loopback by default: anyone who can reach it may try the token)
    #[arg(long, default_value = "127.0.0.1:8090")]
    pub listen: SocketAddr,
}

pub fn run(a: DashboardArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let store = super::study::open_reading(&a.db).await?;
        if !a.listen.ip().is_loopback() {
            tracing::warn!(
                "the dashboard listens on {} (not loopback): anyone who can reach it may try the token",
                a.listen
            );
        }
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("cannot listen on {}", a.listen))?;
        let addr = listener.local_addr()?;
        let access = flyby_dashboard::LocalAccess::new();
        eprintln!(
            "serving {} read-only; log in with the token below (Ctrl-C stops)",
            a.db.display()
        );
        let mut out = std::io::stdout().lock();
        writeln!(out, "dashboard: http://{addr}/")?;
        writeln!(out, "login token: {}", access.token())?;
        out.flush()?;
        drop(out);
        let app = flyby_dashboard::router(store.clone(), Arc::new(access), Default::default());
        axum::serve(listener, app)
            .with_graceful_shutdown(flyby_server::shutdown_signal())
            .await
            .context("serving the dashboard")?;
        store.close().await;
        anyhow::Ok(())
    })
}
