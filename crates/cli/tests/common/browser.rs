//! A real browser for the dashboard's end-to-end tests: headless Debian Chromium driven by
//! `/usr/bin/chromedriver` over WebDriver (fantoccini, plain HTTP to loopback only), with
//! blocking methods for plain `#[test]` functions (each runs on the browser's own tokio runtime,
//! bounded by [`COMMAND`]).
//!
//! Nothing is skipped: without chromedriver or Chromium the test fails, saying what to install.
//! chromedriver runs with a private `TMPDIR` (Chromium's profile and temporary files go there),
//! removed when the [`Browser`] drops, after the session is closed and chromedriver killed.
#![allow(dead_code)]

use std::future::Future;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::elements::Element;
use fantoccini::wd::{Capabilities, WebDriverCompatibleCommand};
use fantoccini::{Client, ClientBuilder, Locator};
use hyper_util::client::legacy::connect::HttpConnector;
use serde_json::{Value, json};

pub const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
pub const CHROMIUM: &str = "/usr/bin/chromium";

/// The bound on one WebDriver command (a page load included).
pub const COMMAND: Duration = Duration::from_secs(60);

/// Where screenshots go: `CARGO_TARGET_TMPDIR/dashboard-screenshots/` (created).
pub fn screenshot_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    std::fs::create_dir_all(&d).expect("create the screenshot folder");
    d
}

/// chromedriver's (non-W3C) log endpoint: `POST /session/{id}/se/log {"type": "browser"}`;
/// reading empties the log.
#[derive(Debug)]
struct GetLog(&'static str);

impl WebDriverCompatibleCommand for GetLog {
    fn endpoint(&self, base: &url::Url, sid: Option<&str>) -> Result<url::Url, url::ParseError> {
        base.join(&format!("session/{}/se/log", sid.expect("a session id")))
    }

    fn method_and_body(&self, _: &url::Url) -> (http::Method, Option<String>) {
        (http::Method::POST, Some(json!({ "type": self.0 }).to_string()))
    }
}

/// One browser console entry.
#[derive(Clone, Debug)]
pub struct ConsoleEntry {
    pub level: String,
    pub message: String,
    /// The page the browser was on when the log was read.
    pub page: String,
}

impl std::fmt::Display for ConsoleEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}] {} (read on {})", self.level, self.message, self.page)
    }
}

/// A headless Chromium session: chromedriver (killed on drop), the WebDriver client (its
/// session closed on drop) and the runtime its futures run on.
pub struct Browser {
    rt: tokio::runtime::Runtime,
    client: Option<Client>,
    driver: Child,
    tmp: PathBuf,
    /// Console entries read but not yet handed out (reading the browser's log empties it).
    pending: Vec<ConsoleEntry>,
}

impl Browser {
    /// Starts chromedriver on a free loopback port and opens a session (1280x900).
    pub fn start() -> Browser {
        for (path, what) in [(CHROMEDRIVER, "chromedriver"), (CHROMIUM, "Chromium")] {
            assert!(
                Path::new(path).exists(),
                "{what} is missing ({path}): the dashboard tests drive a real browser; \
                 install it with `apt-get install chromium chromium-driver` (.ci/run does)"
            );
        }
        let port = super::free_port();
        let tmp = std::env::temp_dir().join(format!("flyby-wd-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&tmp).unwrap();
        let log = tmp.join("chromedriver.log");
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .env("TMPDIR", &tmp)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {CHROMEDRIVER}: {e}"));
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let mut b = Browser {
            rt,
            client: None,
            driver,
            tmp,
            pending: Vec::new(),
        };
        let t = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            if let Ok(Some(s)) = b.driver.try_wait() {
                panic!("chromedriver exited ({s}):\n{}", b.driver_log());
            }
            assert!(
                t.elapsed() < Duration::from_secs(20),
                "chromedriver did not listen on {port} within 20 s:\n{}",
                b.driver_log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let caps: Capabilities = serde_json::from_value(json!({
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": CHROMIUM,
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                         "--disable-dev-shm-usage", "--window-size=1280,900"]
            },
            "goog:loggingPrefs": { "browser": "ALL" }
        }))
        .unwrap();
        let webdriver = format!("http://127.0.0.1:{port}");
        // The client's connection task is spawned on the runtime: connect from within it.
        let connect = async {
            let mut builder = ClientBuilder::new(HttpConnector::new());
            builder.capabilities(caps);
            tokio::time::timeout(Duration::from_secs(60), builder.connect(&webdriver)).await
        };
        let client = match b.rt.block_on(connect) {
            Ok(Ok(c)) => c,
            Ok(Err(e)) => panic!("no WebDriver session ({e}):\n{}", b.driver_log()),
            Err(_) => panic!("no WebDriver session within 60 s:\n{}", b.driver_log()),
        };
        b.client = Some(client);
        b
    }

    fn driver_log(&self) -> String {
        std::fs::read_to_string(self.tmp.join("chromedriver.log")).unwrap_or_default()
    }

    fn c(&self) -> Client {
        self.client.clone().expect("the WebDriver session")
    }

    /// Runs one WebDriver future to completion within [`COMMAND`]; `what` names it in errors.
    fn run<T, E: std::fmt::Display>(
        &self,
        what: &str,
        f: impl Future<Output = Result<T, E>>,
    ) -> Result<T, String> {
        // The timer is made inside the runtime (it needs its time driver).
        match self.rt.block_on(async { tokio::time::timeout(COMMAND, f).await }) {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(format!("{what}: {e}")),
            Err(_) => Err(format!("{what}: no answer within {COMMAND:?}")),
        }
    }

    fn must<T, E: std::fmt::Display>(&self, what: &str, f: impl Future<Output = Result<T, E>>) -> T {
        match self.run(what, f) {
            Ok(v) => v,
            Err(e) => panic!("{e}\n{}", self.context()),
        }
    }

    /// Where the browser is and the start of its page's HTML (for failure messages).
    pub fn context(&self) -> String {
        let c = self.c();
        let url = self
            .run("url", c.current_url())
            .map(|u| u.to_string())
            .unwrap_or_else(|e| e);
        let html = self.run("source", c.source()).unwrap_or_else(|e| e);
        format!(
            "--- browser at {url}; page HTML (first 4000 chars):\n{}",
            excerpt(&html, 4000)
        )
    }

    /// Opens `url` (waits for the page load).
    pub fn goto(&self, url: &str) {
        let c = self.c();
        self.must(&format!("goto {url}"), c.goto(url));
    }

    pub fn url(&self) -> url::Url {
        let c = self.c();
        self.must("current url", c.current_url())
    }

    /// The current page's path (no query).
    pub fn path(&self) -> String {
        self.url().path().to_string()
    }

    /// The current page's HTML (as the DOM serialises now).
    pub fn source(&self) -> String {
        let c = self.c();
        self.must("page source", c.source())
    }

    /// The first element matching `css`; panics with the page when none does.
    pub fn find(&self, css: &str) -> Element {
        let c = self.c();
        self.must(&format!("find `{css}`"), c.find(Locator::Css(css)))
    }

    /// The first element matching `css`, if any.
    pub fn try_find(&self, css: &str) -> Option<Element> {
        self.find_all(css).into_iter().next()
    }

    /// Every element matching `css` (possibly none).
    pub fn find_all(&self, css: &str) -> Vec<Element> {
        let c = self.c();
        self.must(&format!("find all `{css}`"), c.find_all(Locator::Css(css)))
    }

    /// How many elements match `css`.
    pub fn count(&self, css: &str) -> usize {
        self.find_all(css).len()
    }

    /// An element's rendered text.
    pub fn text(&self, e: &Element) -> String {
        self.must("element text", e.text())
    }

    /// The rendered text of the first element matching `css`.
    pub fn text_of(&self, css: &str) -> String {
        let e = self.find(css);
        self.text(&e)
    }

    /// An element's attribute.
    pub fn attr(&self, e: &Element, name: &str) -> Option<String> {
        self.must(&format!("attribute {name}"), e.attr(name))
    }

    /// The attribute `name` of the first element matching `css`.
    pub fn attr_of(&self, css: &str, name: &str) -> Option<String> {
        let e = self.find(css);
        self.attr(&e, name)
    }

    pub fn click(&self, e: &Element) {
        self.must("click", e.click());
    }

    /// Clicks; the WebDriver error (e.g. "element click intercepted") instead of a panic.
    pub fn try_click(&self, e: &Element) -> Result<(), String> {
        self.run("click", e.click())
    }

    /// Clicks the first element matching `css`.
    pub fn click_on(&self, css: &str) {
        let e = self.find(css);
        self.click(&e);
    }

    /// Clears the field matching `css` and types `value` into it.
    pub fn fill(&self, css: &str, value: &str) {
        let e = self.find(css);
        self.must(&format!("clear `{css}`"), e.clear());
        self.must(&format!("type into `{css}`"), e.send_keys(value));
    }

    /// Runs `script` in the page (`arguments` = `args`); what it returns.
    pub fn execute(&self, script: &str, args: Vec<Value>) -> Value {
        let c = self.c();
        self.must(
            &format!("execute `{}`", excerpt(script, 80)),
            c.execute(script, args),
        )
    }

    /// As [`Browser::execute`], the WebDriver error instead of a panic (a page mid-navigation
    /// has no document to run in).
    pub fn try_execute(&self, script: &str, args: Vec<Value>) -> Result<Value, String> {
        let c = self.c();
        self.run("execute", c.execute(script, args))
    }

    /// Runs an asynchronous `script` (it calls `arguments[arguments.length - 1]` with its
    /// answer).
    pub fn execute_async(&self, script: &str, args: Vec<Value>) -> Value {
        let c = self.c();
        self.must(
            &format!("execute async `{}`", excerpt(script, 80)),
            c.execute_async(script, args),
        )
    }

    /// The attribute `name` of the first element matching `css` read in one script (no stale
    /// element between finding and reading); `None` when nothing matches or it lacks it.
    pub fn query_attr(&self, css: &str, name: &str) -> Option<String> {
        let v = self.execute(
            "const e = document.querySelector(arguments[0]); \
             return e ? e.getAttribute(arguments[1]) : null;",
            vec![json!(css), json!(name)],
        );
        v.as_str().map(str::to_string)
    }

    /// The attribute `name` of every element matching `css` (in document order; those that
    /// lack it are left out).
    pub fn query_attrs(&self, css: &str, name: &str) -> Vec<String> {
        let v = self.execute(
            "return Array.from(document.querySelectorAll(arguments[0])) \
             .map(e => e.getAttribute(arguments[1])).filter(a => a !== null);",
            vec![json!(css), json!(name)],
        );
        v.as_array()
            .map(|a| a.iter().filter_map(|x| x.as_str().map(str::to_string)).collect())
            .unwrap_or_default()
    }

    /// The trimmed `textContent` of the first element matching `css` (`None`: none matches).
    pub fn query_text(&self, css: &str) -> Option<String> {
        let v = self.execute(
            "const e = document.querySelector(arguments[0]); \
             return e ? e.textContent.trim() : null;",
            vec![json!(css)],
        );
        v.as_str().map(str::to_string)
    }

    /// How many elements match `css` (read in one script).
    pub fn query_count(&self, css: &str) -> usize {
        let v = self.execute(
            "return document.querySelectorAll(arguments[0]).length;",
            vec![json!(css)],
        );
        v.as_u64().unwrap_or(0) as usize
    }

    /// Waits up to `limit` for `done`, polling every 200 ms; on a timeout, panics with `what`,
    /// the page and the logs of `logs`.
    pub fn wait_until(
        &self,
        what: &str,
        limit: Duration,
        logs: &[&super::Proc],
        mut done: impl FnMut(&Browser) -> bool,
    ) {
        let t = Instant::now();
        while !done(self) {
            if t.elapsed() > limit {
                let all: Vec<String> = logs
                    .iter()
                    .map(|p| format!("--- {}\n{}", p.log.display(), p.log()))
                    .collect();
                panic!(
                    "timed out after {limit:?} waiting for {what}\n{}\n{}",
                    self.context(),
                    all.join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Clicks `e` and waits (bounded by [`COMMAND`]) until another document has loaded: a
    /// marker set on the current one is gone and the new one is complete.
    pub fn click_to_new_page(&self, e: &Element) {
        self.execute("window.__flybyOldPage = 1; return 1;", vec![]);
        self.click(e);
        self.wait_until("the next page to load", COMMAND, &[], |b| {
            // Mid-navigation a script may find no document: not loaded yet.
            b.try_execute(
                "return window.__flybyOldPage === undefined && document.readyState === 'complete';",
                vec![],
            ) == Ok(Value::Bool(true))
        });
    }

    /// Resizes the window to `width` x 900 and checks the page sees that width.
    pub fn set_width(&self, width: u32) {
        let c = self.c();
        self.must(&format!("resize to {width}"), c.set_window_size(width, 900));
        let inner = self.execute("return window.innerWidth", vec![]);
        assert_eq!(
            inner.as_u64(),
            Some(u64::from(width)),
            "window.innerWidth after resizing to {width}"
        );
    }

    /// A PNG of the viewport written to `path`.
    pub fn screenshot(&self, path: &Path) {
        let c = self.c();
        let png = self.must("screenshot", c.screenshot());
        assert!(png.starts_with(b"\x89PNG"), "the screenshot is not a PNG");
        std::fs::write(path, png).unwrap();
    }

    /// The session's cookies as WebDriver sees them (HttpOnly ones included, with their flags).
    pub fn cookies(&self) -> Vec<fantoccini::cookies::Cookie<'static>> {
        let c = self.c();
        self.must("cookies", c.get_all_cookies())
    }

    /// The value of the cookie `name`, if the browser holds one.
    pub fn cookie(&self, name: &str) -> Option<String> {
        self.cookies()
            .into_iter()
            .find(|c| c.name() == name)
            .map(|c| c.value().to_string())
    }

    /// Reads (and so empties) the browser's console log into the pending entries.
    fn drain(&mut self) {
        let c = self.c();
        let page = self
            .run("url", c.current_url())
            .map(|u| u.to_string())
            .unwrap_or_default();
        let logs = self.must("read the console log", c.issue_cmd(GetLog("browser")));
        for e in logs.as_array().cloned().unwrap_or_default() {
            self.pending.push(ConsoleEntry {
                level: e["level"].as_str().unwrap_or("").to_string(),
                message: e["message"].as_str().unwrap_or("").to_string(),
                page: page.clone(),
            });
        }
    }

    /// Every console entry logged since the last call (all levels), in order.
    pub fn console(&mut self) -> Vec<ConsoleEntry> {
        self.drain();
        std::mem::take(&mut self.pending)
    }

    /// The SEVERE console entries (JavaScript errors, failed loads, `console.error`) logged
    /// since the last call to this or [`Browser::console`]; nothing is filtered out.
    pub fn console_errors(&mut self) -> Vec<ConsoleEntry> {
        self.console()
            .into_iter()
            .filter(|e| e.level == "SEVERE")
            .collect()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Some(c) = self.client.take() {
            // Ends the session: chromedriver quits Chromium.
            let _ = self
                .rt
                .block_on(async { tokio::time::timeout(Duration::from_secs(20), c.close()).await });
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
        let _ = std::fs::remove_dir_all(&self.tmp);
    }
}

/// The first `n` characters of `s` (on a character boundary), marked when cut.
pub fn excerpt(s: &str, n: usize) -> String {
    match s.char_indices().nth(n) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s.to_string(),
    }
}
