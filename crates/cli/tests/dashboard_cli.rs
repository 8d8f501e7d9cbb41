//! The web dashboard in a real browser (headless Chromium through chromedriver), against real
//! `flyby serve` / `flyby worker` / `flyby dashboard` processes on loopback (free ports):
//!
//! - login refuses a wrong token and a worker token; a user token lands on the studies page
//!   with an HttpOnly, SameSite=Strict session cookie that scripts cannot read, and the token
//!   appears in no URL or page;
//! - a study page opened while the study runs updates itself without a reload (progress, then
//!   front points, then "completed"), and its front is the API's Pareto front;
//! - a front point opens its candidate, whose objectives are the API's to the bit; the export
//!   links give the API's bytes; the workers page lists the worker alive;
//! - a bad study file is refused naming the key, unknown ids answer "Not found";
//! - a cross-site form posted to the cancel route changes nothing; the page's own cancel
//!   button cancels;
//! - no page overflows horizontally at 1280 or 390 px (screenshots of each, at each width, under
//!   `target/tmp/dashboard-screenshots/`), and the browser console shows no error;
//! - `flyby dashboard` serves a local database read-only: its front, no submit or cancel form,
//!   and a cancel POST (with a valid session and CSRF token) is refused with 403.
//!
//! Every wait is bounded; every process is killed when its handle drops.

mod common;

use std::collections::BTreeSet;
use std::io::{Read, Write};
use std::net::TcpListener;
use std::path::Path;
use std::time::{Duration, Instant};

use common::browser::{Browser, ConsoleEntry, excerpt, screenshot_dir};
use common::{Proc, Server, TinyStudy, USER, WORKER, heavy, http, json_of, start_worker};
use serde_json::{Value, json};

/// The bound on each wait for the page or the service.
const WAIT: Duration = Duration::from_secs(120);

/// The cookie the dashboard's session lives in.
const SESSION: &str = "flyby_session";

/// The study the browser watches: 6 candidates a generation over 4 generations, genes narrow
/// enough that most candidates are feasible (a front from the first generation on).
fn watched() -> TinyStudy {
    TinyStudy {
        population: 6,
        generations: 4,
        arm_length_m: (0.22, 0.32),
        battery: Some((0, 2)),
        ..TinyStudy::new("dash-watched")
    }
}

/// A study that outlasts the test (cancelled from the page).
fn long() -> TinyStudy {
    let mut s = watched();
    s.name = "dash-long".to_string();
    s.generations = 200;
    s
}

/// Failures that do not stop the test (each check goes on to the next), reported together at
/// the end, and the console errors seen on the way.
#[derive(Default)]
struct Report {
    failures: Vec<String>,
    console: Vec<ConsoleEntry>,
}

impl Report {
    fn check(&mut self, ok: bool, what: impl FnOnce() -> String) {
        if !ok {
            let w = what();
            eprintln!("CHECK FAILED: {w}");
            self.failures.push(w);
        }
    }

    /// Reads the console: every SEVERE entry is an error, except the failed loads the test
    /// caused on purpose (`allowed`: the URL and the HTTP status the server was to answer).
    fn console(&mut self, b: &mut Browser, allowed: &[(&str, u16)]) {
        for e in b.console_errors() {
            let expected = allowed.iter().any(|(url, status)| {
                e.message.starts_with(&format!("{url} "))
                    && e.message.contains(&format!("status of {status} "))
            });
            if expected {
                println!("console (expected): {e}");
            } else {
                eprintln!("CONSOLE ERROR: {e}");
                self.console.push(e);
            }
        }
    }

    fn finish(self, logs: &[&Proc]) {
        let mut all = self.failures;
        if !self.console.is_empty() {
            all.push(format!(
                "the browser console logged errors:\n  {}",
                self.console
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("\n  ")
            ));
        }
        if !all.is_empty() {
            let logs: Vec<String> = logs
                .iter()
                .map(|p| format!("--- {}\n{}", p.log.display(), excerpt(&p.log(), 20_000)))
                .collect();
            panic!(
                "{} check(s) failed:\n- {}\n{}",
                all.len(),
                all.join("\n- "),
                logs.join("\n")
            );
        }
    }
}

/// The user's and the worker's tokens appear neither in the page's URL nor in its HTML.
fn no_token_shown(b: &Browser, r: &mut Report, page: &str) {
    let url = b.url().to_string();
    let html = b.source();
    for (who, t) in [("user", USER), ("worker", WORKER)] {
        r.check(!url.contains(t) && !html.contains(t), || {
            format!("{page}: the {who} token is in the page's URL or HTML ({url})")
        });
    }
}

/// At 1280 and 390 px: no horizontal overflow, and a screenshot `NAME-WIDTH.png`; back to
/// 1280 after.
fn widths(b: &Browser, r: &mut Report, name: &str) {
    let dir = screenshot_dir();
    for w in [1280u32, 390] {
        b.set_width(w);
        std::thread::sleep(Duration::from_millis(300));
        let m = b.execute(
            "return [document.documentElement.scrollWidth, window.innerWidth];",
            vec![],
        );
        let (sw, iw) = (m[0].as_u64().unwrap_or(0), m[1].as_u64().unwrap_or(0));
        let wide = if sw > iw + 1 {
            // What sticks out, for the report.
            b.execute(
                "const w = window.innerWidth; return Array.from(document.querySelectorAll('body *'))
                   .filter(e => e.getBoundingClientRect().right > w + 1)
                   .slice(0, 8)
                   .map(e => e.tagName.toLowerCase() + (e.id ? '#' + e.id : '')
                        + (e.className && typeof e.className === 'string' ? '.' + e.className.trim().replace(/\\s+/g, '.') : '')
                        + ' right=' + Math.round(e.getBoundingClientRect().right));",
                vec![],
            )
            .to_string()
        } else {
            String::new()
        };
        r.check(sw <= iw + 1, || {
            format!("{name} page at {w} px overflows horizontally: scrollWidth {sw} > innerWidth {iw}; widest: {wide}")
        });
        let path = dir.join(format!("{name}-{w}.png"));
        b.screenshot(&path);
        println!("screenshot: {}", path.display());
    }
    b.set_width(1280);
}

/// Posts `fields` form-encoded to `path` from the page (same origin, the session cookie sent,
/// redirects not followed); the status (0 for a redirect).
fn post_from_page(b: &Browser, path: &str, fields: &[(&str, &str)]) -> u64 {
    let fields: serde_json::Map<String, Value> =
        fields.iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
    let v = b.execute_async(
        "const done = arguments[arguments.length - 1];
         fetch(arguments[0], {method: 'POST', body: new URLSearchParams(arguments[1]), redirect: 'manual'})
           .then(r => done(r.status), e => done('error: ' + e));",
        vec![json!(path), Value::Object(fields)],
    );
    v.as_u64()
        .unwrap_or_else(|| panic!("POST {path} from the page: {v}"))
}

/// GET `url` with the browser's session cookie: (status, body).
fn get_with_cookie(url: &str, session: &str) -> (u16, Vec<u8>) {
    let r = http()
        .get(url)
        .header("cookie", format!("{SESSION}={session}"))
        .send()
        .unwrap_or_else(|e| panic!("GET {url}: {e}"));
    (r.status().as_u16(), r.bytes().unwrap().to_vec())
}

/// `POST /login` with `token` (redirects not followed): the status and the `Set-Cookie` of
/// the session, if any.
fn post_login(base: &str, token: &str) -> (u16, Option<String>) {
    let client = reqwest::blocking::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .timeout(Duration::from_secs(30))
        .build()
        .unwrap();
    let r = client
        .post(format!("{base}/login"))
        .header("content-type", "application/x-www-form-urlencoded")
        .body(format!("token={token}"))
        .send()
        .unwrap();
    let cookie = r
        .headers()
        .get_all("set-cookie")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .find(|v| v.starts_with(&format!("{SESSION}=")))
        .map(str::to_string);
    (r.status().as_u16(), cookie)
}

/// `GET /v1/studies/ID/pareto` with `accept`: the bytes.
fn api_pareto(s: &Server, id: i64, accept: &str) -> Vec<u8> {
    let r = http()
        .get(format!("{}/v1/studies/{id}/pareto", s.url))
        .bearer_auth(USER)
        .header("accept", accept)
        .send()
        .unwrap();
    assert_eq!(r.status(), 200, "GET /v1/studies/{id}/pareto ({accept})");
    r.bytes().unwrap().to_vec()
}

/// The candidate ids of a Pareto export's `front`.
fn front_ids(v: &Value) -> BTreeSet<String> {
    v["front"]
        .as_array()
        .unwrap_or_else(|| panic!("no front in {v}"))
        .iter()
        .map(|m| m["candidate"].to_string())
        .collect()
}

/// The `data-candidate` ids of the study page's front points.
fn page_front(b: &Browser) -> BTreeSet<String> {
    b.query_attrs("svg#front a.point.front", "data-candidate")
        .into_iter()
        .collect()
}

/// The page's front points are exactly `want` (by candidate, and one point each).
fn check_front(r: &mut Report, b: &Browser, want: &BTreeSet<String>, source: &str) {
    let shown = page_front(b);
    r.check(&shown == want, || {
        format!("the page's front points {shown:?} are not {source} {want:?}")
    });
    let points = b.query_count("svg#front a.point.front");
    r.check(points == want.len(), || {
        format!("{points} a.point.front for {source} of {}", want.len())
    });
}

fn api_status(s: &Server, id: i64) -> String {
    s.get(&format!("/v1/studies/{id}"))["status"]
        .as_str()
        .unwrap_or("")
        .to_string()
}

/// Logs in with `token` on the login page (which the browser is on); waits for the next page.
fn submit_login(b: &Browser, token: &str) {
    b.fill("form#login input#token", token);
    let button = b.find("button#login-submit");
    b.click_to_new_page(&button);
}

/// A one-page site on another loopback port (same site, another origin) whose page posts a
/// form without a CSRF field to `action` as soon as it loads. Its port.
fn attacker_site(action: String) -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let page = format!(
        "<!doctype html><html><head><title>attack</title><link rel=\"icon\" href=\"data:,\"></head>\
         <body><form id=\"f\" method=\"post\" action=\"{action}\">\
         <input type=\"hidden\" name=\"confirm\" value=\"1\"></form>\
         <script>document.getElementById('f').submit();</script></body></html>"
    );
    std::thread::spawn(move || {
        for mut s in listener.incoming().flatten() {
            let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
            let mut buf = [0u8; 4096];
            let mut req = Vec::new();
            while !req.windows(4).any(|w| w == b"\r\n\r\n") {
                match s.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => req.extend_from_slice(&buf[..n]),
                }
            }
            let (status, body) = if req.starts_with(b"GET / ") {
                ("200 OK", page.as_str())
            } else {
                ("404 Not Found", "")
            };
            let _ = write!(
                s,
                "HTTP/1.1 {status}\r\nContent-Type: text/html; charset=utf-8\r\nContent-Length: {}\r\n\
                 Connection: close\r\n\r\n{body}",
                body.len()
            );
        }
    });
    port
}

#[test]
fn dashboard_drives_a_running_study_in_a_real_browser() {
    let _g = heavy();
    let t0 = Instant::now();
    let dir = common::tempdir();
    let d = dir.path();
    let server = Server::start(d);
    let base = server.url.clone();
    let id = server.submit(&watched().toml());
    let mut b = Browser::start();
    let mut r = Report::default();
    println!("screenshots go to {}", screenshot_dir().display());

    // ---- login
    b.goto(&format!("{base}/"));
    assert_eq!(
        b.path(),
        "/login",
        "without a session / is not the login page\n{}",
        b.context()
    );
    r.check(b.query_count("form#login input#token[name=token]") == 1, || {
        format!(
            "the login page has no form#login input#token[name=token]\n{}",
            b.context()
        )
    });
    r.check(b.query_count("#login-error") == 0, || {
        "the login page shows #login-error before any attempt".to_string()
    });
    let login = format!("{base}/login");
    submit_login(&b, "not-a-token-0000000000000000");
    assert_eq!(
        b.path(),
        "/login",
        "a wrong token left the login page\n{}",
        b.context()
    );
    let err = b.query_text("#login-error");
    r.check(
        err.as_deref().is_some_and(|e| e.contains("unknown token")),
        || format!("a wrong token: #login-error is {err:?}, not \"unknown token\""),
    );
    submit_login(&b, WORKER);
    assert_eq!(
        b.path(),
        "/login",
        "a worker token left the login page\n{}",
        b.context()
    );
    let err = b.query_text("#login-error");
    r.check(
        err.as_deref()
            .is_some_and(|e| e.to_lowercase().contains("worker")),
        || format!("a worker token: #login-error is {err:?}, not mentioning the worker"),
    );
    r.check(b.cookie(SESSION).is_none(), || {
        "a refused login set a session cookie".to_string()
    });
    no_token_shown(&b, &mut r, "the refused login page");
    r.console(&mut b, &[(&login, 401), (&login, 403)]);
    // The same answers over plain HTTP: their statuses, and no cookie for a refused token.
    for (token, want) in [("not-a-token-0000000000000000", 401), (WORKER, 403), (USER, 303)] {
        let (status, cookie) = post_login(&base, token);
        r.check(status == want, || {
            format!("POST /login with a {want} token answered {status}")
        });
        r.check((want == 303) == cookie.is_some(), || {
            format!("POST /login answered {status} with Set-Cookie {cookie:?}")
        });
        if let Some(c) = cookie {
            let attrs: Vec<String> = c.split(';').map(|a| a.trim().to_ascii_lowercase()).collect();
            for a in ["httponly", "samesite=strict", "path=/"] {
                r.check(attrs.iter().any(|x| x == a), || {
                    format!("the session cookie lacks {a}: {c}")
                });
            }
        }
    }
    let live = http()
        .get(format!("{base}/live"))
        .send()
        .unwrap()
        .status()
        .as_u16();
    r.check(live == 401, || {
        format!("GET /live without a session answered {live}, not 401")
    });
    submit_login(&b, USER);
    assert_eq!(b.path(), "/", "the user token did not land on /\n{}", b.context());
    assert_eq!(
        b.query_count("table#studies"),
        1,
        "no table#studies after login\n{}",
        b.context()
    );
    let cookies = b.cookies();
    let session = cookies
        .iter()
        .find(|c| c.name() == SESSION)
        .unwrap_or_else(|| panic!("no {SESSION} cookie after login: {cookies:?}"));
    r.check(session.http_only() == Some(true), || {
        format!("the session cookie is not HttpOnly: {session:?}")
    });
    let same_site = session.same_site().map(|s| s.to_string());
    r.check(same_site.as_deref() == Some("Strict"), || {
        format!("the session cookie's SameSite is {same_site:?}, not Strict")
    });
    let session = session.value().to_string();
    let js_cookies = b.execute("return document.cookie;", vec![]);
    let js_cookies = js_cookies.as_str().unwrap_or("");
    r.check(
        !js_cookies.contains(SESSION) && !js_cookies.contains(&session),
        || format!("scripts can read the session cookie: document.cookie = {js_cookies:?}"),
    );
    no_token_shown(&b, &mut r, "the studies page");
    r.check(b.query_count(&format!("tr[data-study=\"{id}\"]")) == 1, || {
        format!("the studies page does not list study {id}")
    });
    for hook in [
        "nav#nav a[href=\"/\"]",
        "nav#nav a[href=\"/workers\"]",
        "nav#nav form#logout",
    ] {
        r.check(b.query_count(hook) >= 1, || {
            format!("the studies page lacks {hook}")
        });
    }
    r.console(&mut b, &[]);

    // ---- the study page, live: opened before any result, the worker started after
    let study_url = format!("{base}/studies/{id}");
    b.goto(&study_url);
    let status = b.query_text("#status");
    assert_eq!(
        status.as_deref(),
        Some("running"),
        "#status of a fresh study\n{}",
        b.context()
    );
    r.check(b.query_text("h1").as_deref() == Some("dash-watched"), || {
        format!(
            "the study page's h1 is {:?}, not the study name",
            b.query_text("h1")
        )
    });
    let finished = |b: &Browser| -> Option<u64> {
        b.query_attr("#progress", "data-candidates-finished")
            .and_then(|v| v.trim().parse().ok())
    };
    let first = finished(&b).unwrap_or_else(|| {
        panic!(
            "#progress has no numeric data-candidates-finished\n{}",
            b.context()
        )
    });
    r.check(
        b.query_attr("#progress", "data-generations-completed")
            .is_some_and(|v| v.trim().parse::<u64>().is_ok()),
        || "#progress has no numeric data-generations-completed".to_string(),
    );
    b.execute("window.__noReload = 1; return 1;", vec![]);
    let no_reload = |b: &Browser| b.execute("return window.__noReload === 1;", vec![]) == Value::Bool(true);
    let worker = start_worker(d, &base, "dash-w", &[], &[]);
    let logs = [&server.proc, &worker];
    b.wait_until(
        "#progress data-candidates-finished to increase without a reload",
        WAIT,
        &logs,
        |b| finished(b).is_some_and(|n| n > first) || !no_reload(b),
    );
    assert!(
        no_reload(&b),
        "the study page reloaded while the study ran\n{}",
        b.context()
    );
    println!(
        "live: candidates finished {first} -> {:?} after {:?}",
        finished(&b),
        t0.elapsed()
    );
    b.wait_until(
        "front points (svg#front a.point.front) to appear without a reload",
        WAIT,
        &logs,
        |b| b.query_count("svg#front a.point.front") > 0 || !no_reload(b),
    );
    assert!(
        no_reload(&b),
        "the study page reloaded while the study ran\n{}",
        b.context()
    );
    println!(
        "live: {} front point(s) after {:?}",
        page_front(&b).len(),
        t0.elapsed()
    );
    r.check(api_status(&server, id) == "running", || {
        "the study completed before its page showed live updates (make it longer)".to_string()
    });
    common::wait_for("the study to complete", Duration::from_secs(180), &logs, || {
        api_status(&server, id) == "completed"
    });
    b.wait_until(
        "#status to read \"completed\" without a reload",
        WAIT,
        &logs,
        |b| b.query_text("#status").as_deref() == Some("completed") || !no_reload(b),
    );
    assert!(
        no_reload(&b),
        "the study page reloaded while the study ran\n{}",
        b.context()
    );
    let pareto: Value = serde_json::from_slice(&api_pareto(&server, id, "application/json")).unwrap();
    let api_front = front_ids(&pareto);
    assert!(
        !api_front.is_empty(),
        "the tiny study has an empty front: {pareto}"
    );
    // The last update may land a moment after the status.
    let t = Instant::now();
    while page_front(&b) != api_front && t.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(200));
    }
    check_front(&mut r, &b, &api_front, "the API's front");
    let others: BTreeSet<String> = b
        .query_attrs("svg#front a.point.other", "data-candidate")
        .into_iter()
        .collect();
    r.check(others.is_disjoint(&api_front), || {
        format!(
            "points both front and other: {:?}",
            others.intersection(&api_front).collect::<Vec<_>>()
        )
    });
    for (cand, href) in b
        .query_attrs("svg#front a.point", "data-candidate")
        .into_iter()
        .zip(b.query_attrs("svg#front a.point", "href"))
    {
        r.check(href.ends_with(&format!("/candidates/{cand}")), || {
            format!("point {cand} links to {href}, not /candidates/{cand}")
        });
    }
    r.check(b.query_count("form#cancel, #cancel-study") == 0, || {
        "a completed study's page still offers to cancel it".to_string()
    });
    for hook in [
        "form#axes select[name=x]",
        "form#axes select[name=y]",
        "svg#hypervolume",
        "svg#parallel",
        "table#candidates tbody tr[data-candidate]",
        "a#export-csv",
        "a#export-json",
    ] {
        r.check(b.query_count(hook) >= 1, || {
            format!("the study page lacks {hook}")
        });
    }
    no_token_shown(&b, &mut r, "the study page");
    r.console(&mut b, &[]);
    widths(&b, &mut r, "study");
    r.console(&mut b, &[]);

    // ---- a front point opens its candidate, with the API's objectives to the bit
    let points = b.find_all("svg#front a.point.front");
    let mut opened = None;
    let mut refused = Vec::new();
    for p in &points {
        let cand = b.attr(p, "data-candidate").unwrap_or_default();
        b.execute("window.__flybyOldPage = 1; return 1;", vec![]);
        match b.try_click(p) {
            Ok(()) => {
                opened = Some(cand);
                break;
            }
            Err(e) => refused.push(format!("{cand}: {e}")),
        }
    }
    if !refused.is_empty() {
        println!("front points that could not be clicked (covered?): {refused:?}");
    }
    let cand =
        opened.unwrap_or_else(|| panic!("no front point could be clicked: {refused:?}\n{}", b.context()));
    b.wait_until("the candidate page", WAIT, &[], |b| {
        b.try_execute(
            "return window.__flybyOldPage === undefined && document.readyState === 'complete';",
            vec![],
        ) == Ok(Value::Bool(true))
    });
    assert_eq!(
        b.path(),
        format!("/candidates/{cand}"),
        "clicking front point {cand}\n{}",
        b.context()
    );
    r.check(
        b.query_text("h1").as_deref() == Some(format!("Candidate {cand}").as_str()),
        || format!("the candidate page's h1 is {:?}", b.query_text("h1")),
    );
    let list = server.get(&format!("/v1/studies/{id}/candidates"));
    let api = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["id"].as_i64() == cand.parse::<i64>().ok())
        .unwrap_or_else(|| panic!("candidate {cand} is not in the API's list: {list}"))
        .clone();
    let api_obj = api["objectives"]
        .as_object()
        .unwrap_or_else(|| panic!("candidate {cand} has no objectives: {api}"));
    let names = b.query_attrs("table#objectives td[data-objective]", "data-objective");
    let values = b.query_attrs("table#objectives td[data-objective]", "data-value");
    r.check(names.len() == values.len(), || {
        format!("some td[data-objective] lack data-value: {names:?} / {values:?}")
    });
    let shown_names: BTreeSet<&str> = names.iter().map(String::as_str).collect();
    let api_names: BTreeSet<&str> = api_obj.keys().map(String::as_str).collect();
    r.check(shown_names == api_names, || {
        format!("the candidate page shows objectives {shown_names:?}, the API has {api_names:?}")
    });
    for (name, value) in names.iter().zip(&values) {
        let page: Option<f64> = value.parse().ok();
        let want = api_obj.get(name).and_then(Value::as_f64);
        r.check(page.is_some() && page == want, || {
            format!("objective {name}: the page says {value:?}, the API {want:?}")
        });
    }
    for hook in ["table#objectives", "svg#airframe", "#trained-by"] {
        r.check(b.query_count(hook) >= 1, || {
            format!("the candidate page lacks {hook}")
        });
    }
    if api["policy_id"].as_i64().is_some() {
        r.check(b.query_count("a#policy") == 1, || {
            "the candidate has a policy but its page no a#policy".to_string()
        });
    }
    no_token_shown(&b, &mut r, "the candidate page");
    r.console(&mut b, &[]);
    widths(&b, &mut r, "candidate");
    r.console(&mut b, &[]);

    // ---- the export links give the API's bytes
    b.goto(&study_url);
    for (link, accept, path) in [
        ("a#export-csv", "text/csv", format!("/studies/{id}/pareto.csv")),
        (
            "a#export-json",
            "application/json",
            format!("/studies/{id}/pareto.json"),
        ),
    ] {
        let href = b.query_attr(link, "href").unwrap_or_default();
        let target = b.url().join(&href).map(|u| u.to_string()).unwrap_or_default();
        r.check(target == format!("{base}{path}"), || {
            format!("{link} links to {href:?}, not {path}")
        });
        let (status, bytes) = get_with_cookie(&format!("{base}{path}"), &session);
        let want = api_pareto(&server, id, accept);
        r.check(status == 200 && bytes == want, || {
            format!(
                "GET {path} answered {status} with {} bytes not the API's {} ({accept}):\n{}\n---\n{}",
                bytes.len(),
                want.len(),
                excerpt(&String::from_utf8_lossy(&bytes), 600),
                excerpt(&String::from_utf8_lossy(&want), 600)
            )
        });
    }
    r.console(&mut b, &[]);

    // ---- the workers page
    b.goto(&format!("{base}/workers"));
    let alive = b.query_text("table#workers tr[data-worker=\"dash-w\"] td.alive");
    r.check(alive.as_deref() == Some("alive"), || {
        format!(
            "the workers page: td.alive of dash-w is {alive:?}\n{}",
            b.context()
        )
    });
    no_token_shown(&b, &mut r, "the workers page");
    r.console(&mut b, &[]);
    widths(&b, &mut r, "workers");
    r.console(&mut b, &[]);

    // ---- bad input: study files with an unknown key and a value out of range, unknown ids
    for (what, from, to, key) in [
        (
            "an unknown key",
            "population = 6",
            "populaton = 6",
            "search.populaton",
        ),
        (
            "a value out of range",
            "population = 6",
            "population = 0",
            "search.population",
        ),
    ] {
        b.goto(&format!("{base}/"));
        let bad = watched().toml().replace(from, to);
        assert!(bad.contains(to));
        b.fill("form#submit textarea#study-text", &bad);
        let button = b.find("form#submit button#submit-study");
        b.click_to_new_page(&button);
        assert_eq!(b.path(), "/studies", "submitting {what}\n{}", b.context());
        // The page shows the API's error for the same file: its code, its field, its message.
        let (status, api_err) = common::call(
            "POST",
            &format!("{base}/v1/studies"),
            Some(USER),
            Some(("application/toml", bad.as_bytes().to_vec())),
        );
        assert_eq!(status, 422, "the API took {what}: {api_err}");
        let api_err = &api_err["error"];
        let (want_code, want_field, want_message) = (
            api_err["code"].as_str().unwrap_or(""),
            api_err["field"].as_str().unwrap_or(""),
            api_err["message"].as_str().unwrap_or(""),
        );
        assert_eq!(want_field, key, "the API's error for {what}: {api_err}");
        let shown = b.query_text("#submit-error").unwrap_or_default();
        let field = b.query_text("#submit-error [data-field]");
        r.check(field.as_deref() == Some(want_field), || {
            format!(
                "{what}: #submit-error [data-field] is {field:?}, not the API's field {want_field:?}; \
                 #submit-error reads {shown:?}"
            )
        });
        let code = b.query_text("#submit-error [data-code]");
        let code_attr = b.query_attr("#submit-error [data-code]", "data-code");
        r.check(
            code.as_deref() == Some(want_code) || code_attr.as_deref() == Some(want_code),
            || {
                format!(
                    "{what}: #submit-error [data-code] is {code:?} (attribute {code_attr:?}), \
                     not the API's {want_code:?}"
                )
            },
        );
        r.check(shown.contains(want_message), || {
            format!("{what}: #submit-error reads {shown:?}, without the API's message {want_message:?}")
        });
        r.check(b.query_count("table#studies") == 1, || {
            format!("{what}: the refused submission's page is not the studies page")
        });
        let listed = server.get("/v1/studies");
        r.check(listed.to_string().matches("dash-watched").count() == 1, || {
            format!("{what}: the bad file was stored: {listed}")
        });
        r.console(&mut b, &[(&format!("{base}/studies"), 422)]);
    }
    let mut missing = Vec::new();
    for path in ["/studies/999999", "/candidates/999999", "/no-such-page"] {
        b.goto(&format!("{base}{path}"));
        let h1 = b.query_text("h1");
        r.check(h1.as_deref() == Some("Not found"), || {
            format!("{path}: h1 is {h1:?}, not \"Not found\"")
        });
        missing.push(format!("{base}{path}"));
    }
    let allowed: Vec<(&str, u16)> = missing.iter().map(|u| (u.as_str(), 404)).collect();
    r.console(&mut b, &allowed);

    // ---- cancel: a cross-site form changes nothing, the page's button cancels
    let id2 = server.submit(&long().toml());
    b.goto(&format!("{base}/"));
    r.check(
        b.query_count(&format!("form.cancel[data-study=\"{id2}\"] button")) == 1,
        || format!("the studies page has no form.cancel[data-study={id2}] for the running study"),
    );
    let st = b.query_text(&format!("tr[data-study=\"{id}\"] td.status"));
    r.check(st.as_deref() == Some("completed"), || {
        format!("study {id}'s td.status is {st:?}")
    });
    let st = b.query_text(&format!("tr[data-study=\"{id2}\"] td.status"));
    r.check(st.as_deref() == Some("running"), || {
        format!("study {id2}'s td.status is {st:?}")
    });
    r.check(b.query_count("td.progress") >= 2, || {
        "the studies page lacks td.progress".to_string()
    });
    r.console(&mut b, &[]);
    widths(&b, &mut r, "studies");
    r.console(&mut b, &[]);
    let cancel_url = format!("{base}/studies/{id2}/cancel");
    let evil = attacker_site(cancel_url.clone());
    b.goto(&format!("http://127.0.0.1:{evil}/"));
    b.wait_until("the cross-site form to post", WAIT, &logs, |b| {
        b.url().port() == Some(server.port)
    });
    std::thread::sleep(Duration::from_secs(1));
    let landed = b.path();
    assert_eq!(
        api_status(&server, id2),
        "running",
        "a cross-site form cancelled study {id2} (the browser landed on {landed})\n{}",
        b.context()
    );
    r.check(landed == format!("/studies/{id2}/cancel"), || {
        format!("the cross-site cancel landed on {landed}, not the 403 page")
    });
    r.console(&mut b, &[(&cancel_url, 403)]);
    // Nor does a POST with the session cookie but without the CSRF field, from no page at all.
    let bare = http()
        .post(&cancel_url)
        .header("cookie", format!("{SESSION}={session}"))
        .header("content-type", "application/x-www-form-urlencoded")
        .body("confirm=1")
        .send()
        .unwrap()
        .status()
        .as_u16();
    r.check(bare == 403, || {
        format!("a cancel POST without csrf answered {bare}, not 403")
    });
    assert_eq!(
        api_status(&server, id2),
        "running",
        "a cancel POST without csrf cancelled the study"
    );
    let (live, stamp) = get_with_cookie(&format!("{base}/live?study={id2}"), &session);
    let stamp: Value = serde_json::from_slice(&stamp).unwrap_or(Value::Null);
    r.check(live == 200 && stamp["stamp"].is_string(), || {
        format!("GET /live?study={id2} with the session answered {live}: {stamp}")
    });
    b.goto(&format!("{base}/studies/{id2}"));
    let button = b.find("form#cancel button#cancel-study");
    b.click_to_new_page(&button);
    common::wait_for(
        "the study to be cancelled",
        Duration::from_secs(30),
        &logs,
        || api_status(&server, id2) == "cancelled",
    );
    r.check(b.path() == format!("/studies/{id2}"), || {
        format!("after cancelling, the browser is on {}", b.path())
    });
    let t = Instant::now();
    while b.query_text("#status").as_deref() != Some("cancelled") && t.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let st = b.query_text("#status");
    r.check(st.as_deref() == Some("cancelled"), || {
        format!("the cancelled study's #status is {st:?}")
    });
    r.console(&mut b, &[]);
    println!("the dashboard test took {:?}", t0.elapsed());
    drop(b);
    r.finish(&logs);
}

#[test]
fn read_only_dashboard_serves_a_local_database() {
    let _g = heavy();
    let dir = common::tempdir();
    let d = dir.path();
    let mut local = watched();
    local.name = "dash-local".to_string();
    local.generations = 1;
    local.write(d, "local.toml");
    let done = json_of(
        "study run",
        &common::flyby(d, &["study", "run", "local.toml", "--db", "local.db", "--json"]),
    );
    assert_eq!(done["status"], "completed", "{done}");
    let id = done["id"].as_i64().unwrap();
    let export = json_of(
        "pareto export",
        &common::flyby(
            d,
            &[
                "pareto",
                "export",
                &id.to_string(),
                "--db",
                "local.db",
                "--format",
                "json",
            ],
        ),
    );
    let want_front = front_ids(&export);
    assert!(!want_front.is_empty(), "{export}");

    let port = common::free_port();
    let listen = format!("127.0.0.1:{port}");
    let out = d.join("dashboard.out");
    let log = d.join("dashboard.log");
    let child = common::command(d, &["dashboard", "--db", "local.db", "--listen", &listen])
        .env("FLYBY_LOG", "info")
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("start flyby dashboard");
    let mut dash = Proc { child, log };
    let stdout = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    let mut token = None;
    let t = Instant::now();
    while token.is_none() {
        if let Ok(Some(s)) = dash.child.try_wait() {
            panic!("flyby dashboard exited ({s}):\n{}\n{}", stdout(&out), dash.log());
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "flyby dashboard printed no login token within 60 s:\n{}\n{}",
            stdout(&out),
            dash.log()
        );
        token = stdout(&out)
            .lines()
            .find_map(|l| l.strip_prefix("login token: "))
            .map(|t| t.trim().to_string())
            .filter(|t| t.len() == 64 && t.bytes().all(|b| b.is_ascii_hexdigit()));
        std::thread::sleep(Duration::from_millis(100));
    }
    let token = token.unwrap();
    let base = format!("http://{listen}");
    let mut r = Report::default();
    let printed = stdout(&out);
    r.check(
        printed.lines().next() == Some(format!("dashboard: {base}/").as_str()),
        || format!("flyby dashboard's first line is not `dashboard: {base}/`:\n{printed}"),
    );

    let mut b = Browser::start();
    b.goto(&format!("{base}/"));
    assert_eq!(
        b.path(),
        "/login",
        "without a session / is not the login page\n{}",
        b.context()
    );
    submit_login(&b, &token);
    assert_eq!(
        b.path(),
        "/",
        "the printed token did not land on /\n{}",
        b.context()
    );
    r.check(
        b.query_count(&format!("table#studies tr[data-study=\"{id}\"]")) == 1,
        || format!("the studies page does not list study {id}\n{}", b.context()),
    );
    let row = b
        .query_text(&format!("tr[data-study=\"{id}\"]"))
        .unwrap_or_default();
    r.check(row.contains("dash-local"), || {
        format!("study {id}'s row does not name it: {row:?}")
    });
    r.check(
        b.query_count("form#submit, #study-text, #submit-study") == 0,
        || "the read-only studies page has a submit form".to_string(),
    );
    r.check(b.query_count("form.cancel") == 0, || {
        "the read-only studies page has a cancel form".to_string()
    });
    let page_html = b.source();
    r.check(!page_html.contains(&token), || {
        "the login token is in the studies page".to_string()
    });
    r.console(&mut b, &[]);

    b.goto(&format!("{base}/studies/{id}"));
    check_front(&mut r, &b, &want_front, "`pareto export`'s front");
    r.check(b.query_count("form#cancel, #cancel-study") == 0, || {
        "the read-only study page has a cancel form".to_string()
    });
    let csrf = b.query_attr("form#logout input[name=csrf]", "value");
    r.check(csrf.is_some(), || "form#logout has no csrf field".to_string());
    let csrf = csrf.unwrap_or_default();
    let cancel = post_from_page(&b, &format!("/studies/{id}/cancel"), &[("csrf", &csrf)]);
    r.check(cancel == 403, || {
        format!("a read-only cancel POST (session and csrf given) answered {cancel}, not 403")
    });
    let submit = post_from_page(&b, "/studies", &[("csrf", &csrf), ("study", &watched().toml())]);
    r.check(submit == 403, || {
        format!("a read-only submit POST (session and csrf given) answered {submit}, not 403")
    });
    b.goto(&format!("{base}/studies/{id}"));
    let st = b.query_text("#status");
    r.check(st.as_deref() == Some("completed"), || {
        format!("after the refused POSTs #status is {st:?}")
    });
    r.console(
        &mut b,
        &[
            (&format!("{base}/studies/{id}/cancel"), 403),
            (&format!("{base}/studies"), 403),
        ],
    );
    drop(b);
    r.check(dash.terminate(Duration::from_secs(10)), || {
        "flyby dashboard did not exit 0 within 10 s of SIGTERM".to_string()
    });
    r.finish(&[&dash]);
}
