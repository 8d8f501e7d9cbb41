//! The accept loop: the server's own, in place of `axum::serve`, so that connections are
//! bounded before any request is read.
//!
//! - At most `limits.max_connections` connections in all and `limits.max_connections_per_ip`
//!   from one peer address. A connection over either cap is answered `503 unavailable`
//!   (`Connection: close`, `Retry-After: 1`) without reading it, and closed (over TLS, only
//!   closed); a client retries it like any 503 or closed connection.
//! - A connection must deliver a complete request head within `limits.header_read_timeout_ms`
//!   of being ready for one (when it opens, and after each response on a kept-alive one), or
//!   it is closed: the same timer bounds slow headers and idle connections.
//! - With TLS (`--tls-cert`, `--tls-key`: rustls, TLS 1.2 and 1.3, HTTP/1.1 by ALPN) the
//!   handshake must also finish within the header-read timeout.
//! - On shutdown the listener closes, idle connections close at once, and requests in flight
//!   get `drain` to finish.

use std::collections::HashMap;
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio_rustls::TlsAcceptor;

use crate::config::TlsFiles;
use crate::error::ServerError;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;

use crate::metrics::{Metrics, ReasonLabels};

/// What bounds the connections.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConnLimits {
    pub max_total: usize,
    pub max_per_ip: usize,
    pub header_read_timeout: Duration,
    /// How long requests in flight get to finish after shutdown begins.
    pub drain: Duration,
}

/// The answer to a connection over a cap, written without reading the request.
const BUSY: &[u8] = b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n\
connection: close\r\nretry-after: 1\r\ncontent-length: 102\r\n\r\n\
{\"error\":{\"code\":\"unavailable\",\"message\":\"too many connections; retry with the connections you have\"}}";

/// Open connections by peer address.
#[derive(Default)]
struct PerIp(Mutex<HashMap<IpAddr, usize>>);

/// One admitted connection: its share of both caps, given back when it is dropped.
struct Slot {
    per_ip: Arc<PerIp>,
    ip: IpAddr,
    _permit: OwnedSemaphorePermit,
    open: Gauge,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut m = self
            .per_ip
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(n) = m.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                m.remove(&self.ip);
            }
        }
        self.open.dec();
    }
}

/// Why a connection was turned away.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Refused {
    Total,
    PerIp,
}

impl Refused {
    fn as_str(self) -> &'static str {
        match self {
            Refused::Total => "max_connections",
            Refused::PerIp => "max_connections_per_ip",
        }
    }
}

struct Admission {
    limits: ConnLimits,
    total: Arc<Semaphore>,
    per_ip: Arc<PerIp>,
    open: Gauge,
    refused: Family<ReasonLabels, Counter>,
    /// Unix seconds of the last warning about refused connections (one a second at most).
    last_warned: AtomicI64,
}

impl Admission {
    fn admit(&self, ip: IpAddr) -> Result<Slot, Refused> {
        let permit = self
            .total
            .clone()
            .try_acquire_owned()
            .map_err(|_| Refused::Total)?;
        {
            let mut m = self
                .per_ip
                .0
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            let n = m.entry(ip).or_insert(0);
            if *n >= self.limits.max_per_ip {
                return Err(Refused::PerIp);
            }
            *n += 1;
        }
        self.open.inc();
        Ok(Slot {
            per_ip: self.per_ip.clone(),
            ip,
            _permit: permit,
            open: self.open.clone(),
        })
    }

    /// Turns a connection away: a plain-HTTP one gets the 503 first, a TLS one (which could
    /// not read it before a handshake) only the close.
    fn refuse(&self, stream: TcpStream, peer: SocketAddr, why: Refused, tls: bool) {
        self.refused
            .get_or_create(&ReasonLabels {
                reason: why.as_str().into(),
            })
            .inc();
        // A fresh socket's send buffer takes the whole answer; a client that cannot take it
        // gets the close alone. Either way it is not waited for.
        if !tls {
            let _ = stream.try_write(BUSY);
        }
        drop(stream);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() as i64);
        if self.last_warned.swap(now, Ordering::Relaxed) != now {
            let cap = match why {
                Refused::Total => self.limits.max_total,
                Refused::PerIp => self.limits.max_per_ip,
            };
            tracing::warn!(%peer, cap, "connection refused: limits.{} reached", why.as_str());
        }
    }
}

/// Serves `app` on `listener` until `shutdown` resolves, within `limits`.
pub(crate) async fn serve_connections(
    listener: TcpListener,
    app: Router,
    limits: ConnLimits,
    tls: Option<TlsAcceptor>,
    metrics: &Metrics,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let admission = Admission {
        limits,
        total: Arc::new(Semaphore::new(limits.max_total)),
        per_ip: Arc::new(PerIp::default()),
        open: metrics.connections_open.clone(),
        refused: metrics.connections_refused.clone(),
        last_warned: AtomicI64::new(0),
    };
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout)
        .keep_alive(true);
    let graceful = GracefulShutdown::new();
    let service = TowerToHyperService::new(app);
    tokio::pin!(shutdown);
    loop {
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors or memory: the connections in flight keep
                    // going; accepting resumes when some close.
                    tracing::error!("accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let slot = match admission.admit(peer.ip()) {
            Ok(s) => s,
            Err(why) => {
                admission.refuse(stream, peer, why, tls.is_some());
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        let watcher = graceful.watcher();
        let http = http.clone();
        let service = service.clone();
        let tls = tls.clone();
        let handshake = limits.header_read_timeout;
        tokio::spawn(async move {
            let served = match tls {
                None => serve_one(&http, watcher, TokioIo::new(stream), service).await,
                Some(acceptor) => match tokio::time::timeout(handshake, acceptor.accept(stream)).await {
                    Ok(Ok(s)) => serve_one(&http, watcher, TokioIo::new(s), service).await,
                    Ok(Err(e)) => Err(format!("TLS handshake: {e}")),
                    Err(_) => Err("TLS handshake: timed out".into()),
                },
            };
            if let Err(e) = served {
                tracing::debug!(%peer, "connection ended: {e}");
            }
            drop(slot);
        });
    }
    drop(listener);
    tokio::select! {
        _ = graceful.shutdown() => {}
        _ = tokio::time::sleep(limits.drain) => {
            tracing::warn!("shutdown: requests still in flight after {} s are dropped", limits.drain.as_secs());
        }
    }
    Ok(())
}

async fn serve_one<I>(
    http: &hyper::server::conn::http1::Builder,
    watcher: hyper_util::server::graceful::Watcher,
    io: TokioIo<I>,
    service: TowerToHyperService<Router>,
) -> Result<(), String>
where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    watcher
        .watch(http.serve_connection(io, service))
        .await
        .map_err(|e| e.to_string())
}

/// The TLS acceptor of `files`: the certificate chain (leaf first) and its private key, PEM.
pub(crate) fn tls_acceptor(files: &TlsFiles) -> Result<TlsAcceptor, ServerError> {
    use rustls_pki_types::pem::PemObject;
    use rustls_pki_types::{CertificateDer, PrivateKeyDer};
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&files.cert)
        .and_then(|it| it.collect::<Result<Vec<_>, _>>())
        .map_err(|e| ServerError::Tls(format!("certificate {}: {e}", files.cert.display())))?;
    if certs.is_empty() {
        return Err(ServerError::Tls(format!(
            "certificate {}: no PEM CERTIFICATE block in it",
            files.cert.display()
        )));
    }
    let key = PrivateKeyDer::from_pem_file(&files.key)
        .map_err(|e| ServerError::Tls(format!("private key {}: {e}", files.key.display())))?;
    // ring, the one provider built in: aws-lc-rs (rustls's default, with post-quantum key
    // exchange) needs a C and CMake build on every machine that builds FlyBy.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| ServerError::Tls(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| {
            ServerError::Tls(format!(
                "{} and {} do not make a usable pair: {e}",
                files.cert.display(),
                files.key.display()
            ))
        })?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_busy_answer_is_one_well_formed_response() {
        let text = std::str::from_utf8(BUSY).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        let len: usize = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length: "))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(len, body.len());
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["error"]["code"], "unavailable");
    }

    #[test]
    fn slots_are_counted_per_address_and_given_back() {
        let limits = ConnLimits {
            max_total: 3,
            max_per_ip: 2,
            header_read_timeout: Duration::from_secs(1),
            drain: Duration::from_secs(1),
        };
        let a = Admission {
            limits,
            total: Arc::new(Semaphore::new(3)),
            per_ip: Arc::new(PerIp::default()),
            open: Gauge::default(),
            refused: Family::default(),
            last_warned: AtomicI64::new(0),
        };
        let one: IpAddr = "127.0.0.2".parse().unwrap();
        let two: IpAddr = "127.0.0.3".parse().unwrap();
        let s1 = a.admit(one).unwrap();
        let _s2 = a.admit(one).unwrap();
        assert_eq!(a.admit(one).err(), Some(Refused::PerIp));
        let _s3 = a.admit(two).unwrap();
        assert_eq!(a.admit(two).err(), Some(Refused::Total));
        drop(s1);
        assert_eq!(a.open.get(), 2);
        let _s4 = a.admit(one).unwrap();
        assert_eq!(a.per_ip.0.lock().unwrap().get(&one), Some(&2));
    }
}
