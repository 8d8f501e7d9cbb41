//! The deployment files under `deploy/` name only what the real binary has: every
//! `flyby serve ...` / `flyby worker ...` found in them (systemd `ExecStart=`, Kubernetes
//! `args:`/`command:` lists, the Slurm `srun` line, the Dockerfile's `CMD` and the commands in
//! their comments) uses flags that `flyby serve --help` / `flyby worker --help` list, with a
//! listed value where the help gives the possible values, and every `FLYBY_*` name in a file is
//! one the help of the subcommand that file runs documents (`[env: NAME=]` of a flag, or the
//! long about text for the variables read directly: FLYBY_USER_TOKEN, FLYBY_LOG). The
//! Kubernetes manifests keep the service's invariants: liveness on /livez (no database),
//! readiness and startup on /readyz, one server replica
//! replaced with Recreate and its database directory on the PersistentVolumeClaim, a GPU for
//! each worker, stop timeouts longer than the worker's grace period.
//!
//! Plain string parsing, no YAML or INI parser: the extraction is tested below on each form
//! it reads, so a file it could not read would fail the "finds every invocation" check
//! instead of passing unchecked.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

const SUBCOMMANDS: [&str; 2] = ["serve", "worker"];
/// The worker's `--grace-s` when an invocation does not pass one.
const DEFAULT_GRACE_S: u64 = 120;
/// Where each subcommand must be found at least once: a file under the path runs it.
const EXPECTED: [(&str, &str); 6] = [
    ("deploy/systemd/", "serve"),
    ("deploy/systemd/", "worker"),
    ("deploy/k8s/", "serve"),
    ("deploy/k8s/", "worker"),
    ("deploy/slurm/", "worker"),
    ("deploy/Dockerfile", "serve"),
];

struct DeployFile {
    /// `deploy/...`, as the messages name it.
    rel: String,
    text: String,
}

fn deploy_files() -> Vec<DeployFile> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy");
    let mut paths = Vec::new();
    walk(&root, &mut paths);
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let rel = format!("deploy/{}", p.strip_prefix(&root).unwrap().display());
            let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{rel}: {e}"));
            DeployFile { rel, text }
        })
        .collect()
}

/// `flyby SUB --help`, run with no FLYBY_* variable set (clap prints their values).
fn help(sub: &str) -> String {
    let out = common::flyby_anywhere(&[sub, "--help"]);
    assert!(
        out.status.success(),
        "`flyby {sub} --help` failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("help is UTF-8")
}

// ---------------------------------------------------------------- extraction

/// One `flyby serve|worker ...` in a file: what follows the subcommand, each argument with
/// its 1-based line.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Invocation {
    line: usize,
    sub: &'static str,
    args: Vec<(usize, String)>,
}

impl Invocation {
    /// The flags (`--name` of `--name=value` too), with their lines.
    fn flags(&self) -> Vec<(usize, &str)> {
        self.args
            .iter()
            .filter_map(|(l, a)| {
                let name = a.split('=').next().unwrap();
                is_flag(name).then_some((*l, name))
            })
            .collect()
    }

    /// The value given to `flag`, as `--flag value` or `--flag=value`.
    fn value_of(&self, flag: &str) -> Option<&str> {
        let mut it = self.args.iter();
        while let Some((_, a)) = it.next() {
            if a == flag {
                return it.next().map(|(_, v)| v.as_str());
            }
            if let Some(v) = a.strip_prefix(flag).and_then(|r| r.strip_prefix('=')) {
                return Some(v);
            }
        }
        None
    }

    fn grace_s(&self) -> u64 {
        self.value_of("--grace-s")
            .map(|v| {
                v.parse()
                    .unwrap_or_else(|_| panic!("--grace-s {v} is not whole seconds"))
            })
            .unwrap_or(DEFAULT_GRACE_S)
    }
}

fn is_flag(t: &str) -> bool {
    t.strip_prefix("--")
        .or_else(|| t.strip_prefix('-'))
        .is_some_and(|r| r.starts_with(|c: char| c.is_ascii_alphabetic()))
}

fn subcommand(t: &str) -> Option<&'static str> {
    SUBCOMMANDS.into_iter().find(|s| *s == t)
}

/// Quotes, brackets and list commas around a word, as shell, YAML and JSON put them.
fn clean(t: &str) -> String {
    t.trim()
        .trim_matches(|c| matches!(c, '"' | '\'' | '`' | '[' | ']' | ','))
        .to_string()
}

/// The binary: `flyby`, a path to it, `ExecStart=` with its prefixes, or the image `flyby:TAG`.
fn names_flyby(t: &str) -> bool {
    let t = t
        .rsplit('=')
        .next()
        .unwrap()
        .trim_start_matches(['-', '@', ':', '+', '!']);
    let base = t.rsplit('/').next().unwrap();
    base == "flyby" || base.starts_with("flyby:")
}

/// Shell-like lines, comments included (their example commands are checked too): a line
/// ending in `\` goes on on the next one.
fn logical_lines(text: &str) -> Vec<Vec<(usize, String)>> {
    let mut lines = Vec::new();
    let mut current: Vec<(usize, String)> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let content = raw.trim_start().trim_start_matches('#').trim_end();
        let (body, continues) = match content.strip_suffix('\\') {
            Some(b) => (b, true),
            None => (content, false),
        };
        current.extend(body.split_whitespace().map(|t| (i + 1, t.to_string())));
        if !continues {
            lines.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        lines.push(current);
    }
    lines
}

/// `... flyby SUB args` on a command line, up to the end of the command.
fn command_line_invocations(text: &str) -> Vec<Invocation> {
    let mut found = Vec::new();
    for tokens in logical_lines(text) {
        for k in 0..tokens.len().saturating_sub(1) {
            let (line, first) = &tokens[k];
            let Some(sub) = subcommand(&clean(&tokens[k + 1].1)) else {
                continue;
            };
            if !names_flyby(&clean(first)) {
                continue;
            }
            let mut args = Vec::new();
            for (l, raw) in &tokens[k + 2..] {
                if matches!(raw.as_str(), "&" | "&&" | "|" | "||" | ";" | ")") || raw.starts_with('#') {
                    break;
                }
                args.push((*l, clean(raw.trim_end_matches(';'))));
                if raw.ends_with(';') {
                    break;
                }
            }
            found.push(Invocation {
                line: *line,
                sub,
                args,
            });
        }
    }
    found
}

/// An exec-form list (`["flyby", "serve", ...]`, `["serve", ...]` after an ENTRYPOINT of
/// flyby, a Kubernetes `args:`) that runs a subcommand.
fn list_invocation(items: &[(usize, String)]) -> Option<Invocation> {
    let start = usize::from(items.first().is_some_and(|(_, t)| names_flyby(t)));
    let (line, first) = items.get(start)?;
    let sub = subcommand(first)?;
    Some(Invocation {
        line: *line,
        sub,
        args: items[start + 1..].to_vec(),
    })
}

fn indent(line: &str) -> usize {
    line.len() - line.trim_start().len()
}

/// The lists of Dockerfile `CMD`/`ENTRYPOINT`/`RUN [...]` and of YAML `args:`/`command:`, in
/// flow (`[a, b]`, over several lines too) or block (`- a` lines) style.
fn list_invocations(text: &str) -> Vec<Invocation> {
    let lines: Vec<&str> = text.lines().collect();
    let mut found = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        let t = t.strip_prefix("- ").unwrap_or(t);
        let rest = ["args:", "command:", "CMD", "ENTRYPOINT", "RUN"]
            .iter()
            .find_map(|k| t.strip_prefix(k))
            .map(str::trim);
        let Some(rest) = rest else { continue };
        let mut items = Vec::new();
        if let Some(flow) = rest.strip_prefix('[') {
            let mut j = i;
            let mut segment = flow;
            loop {
                let (inside, done) = match segment.find(']') {
                    Some(end) => (&segment[..end], true),
                    None => (segment, false),
                };
                items.extend(
                    inside
                        .split(',')
                        .map(clean)
                        .filter(|s| !s.is_empty())
                        .map(|s| (j + 1, s)),
                );
                j += 1;
                if done || j == lines.len() {
                    break;
                }
                segment = lines[j];
            }
        } else if rest.is_empty() || rest.starts_with('#') {
            let key_indent = indent(line);
            for (j, item) in lines.iter().enumerate().skip(i + 1) {
                let it = item.trim_start();
                if it.is_empty() || it.starts_with('#') {
                    continue;
                }
                let Some(value) = it
                    .strip_prefix("- ")
                    .or(it.strip_prefix('-').filter(|r| r.is_empty()))
                else {
                    break;
                };
                if indent(item) < key_indent {
                    break;
                }
                let value = match value.find(" #") {
                    Some(c) => &value[..c],
                    None => value,
                };
                items.push((j + 1, clean(value)));
            }
        }
        found.extend(list_invocation(&items));
    }
    found
}

fn invocations(text: &str) -> Vec<Invocation> {
    let mut all = command_line_invocations(text);
    all.extend(list_invocations(text));
    all.sort();
    all.dedup();
    all
}

/// Every FLYBY_* name in the text, with its line.
fn env_names(text: &str) -> Vec<(usize, String)> {
    let word = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let b = line.as_bytes();
        let mut from = 0;
        while let Some(pos) = line[from..].find("FLYBY_") {
            let start = from + pos;
            let mut end = start + "FLYBY_".len();
            while end < b.len() && (b[end].is_ascii_uppercase() || b[end].is_ascii_digit() || b[end] == b'_')
            {
                end += 1;
            }
            let name = line[start..end].trim_end_matches('_');
            if (start == 0 || !word(b[start - 1])) && name.len() > "FLYBY_".len() {
                found.push((i + 1, name.to_string()));
            }
            from = end;
        }
    }
    found
}

/// `word` stands in `text` as a whole word: `--db` is not found in `--db-path`, `FLYBY_LOG`
/// not in `FLYBY_LOG_FORMAT`.
fn mentions(text: &str, word: &str) -> bool {
    let part = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-';
    text.match_indices(word).any(|(i, _)| {
        !text[..i].chars().next_back().is_some_and(part)
            && !text[i + word.len()..].chars().next().is_some_and(part)
    })
}

/// The possible values that clap lists for `flag`, in the help block of that flag
/// (`[possible values: a, b]`, or a `Possible values:` list of `- a: ...` lines); None when
/// the help gives none.
fn possible_values(help: &str, flag: &str) -> Option<Vec<String>> {
    let lines: Vec<&str> = help.lines().collect();
    let is_flag_line = |l: &str| {
        let t = l.trim_start();
        t.starts_with("--") || (t.starts_with('-') && t.get(2..4) == Some(", "))
    };
    let start = lines
        .iter()
        .position(|l| is_flag_line(l) && l.split([' ', ',', '=']).any(|w| w == flag))?;
    let end = (start + 1..lines.len())
        .find(|&k| is_flag_line(lines[k]))
        .unwrap_or(lines.len());
    let block = &lines[start..end];
    for (k, l) in block.iter().enumerate() {
        if let Some(p) = l.find("[possible values: ") {
            let list = &l[p + "[possible values: ".len()..];
            let list = &list[..list.find(']')?];
            return Some(list.split(", ").map(str::to_string).collect());
        }
        if l.trim() == "Possible values:" {
            return Some(
                block[k + 1..]
                    .iter()
                    .map_while(|v| v.trim().strip_prefix("- "))
                    .map(|v| v.split(':').next().unwrap().trim().to_string())
                    .collect(),
            );
        }
    }
    None
}

/// What the files name that the helps do not list, one message each, naming file and line.
fn problems(files: &[DeployFile], helps: &[(&'static str, String)]) -> Vec<String> {
    let help_of = |sub: &str| {
        helps
            .iter()
            .find(|(s, _)| *s == sub)
            .map(|(_, h)| h.as_str())
            .unwrap()
    };
    let mut problems = Vec::new();
    for f in files {
        let calls = invocations(&f.text);
        for call in &calls {
            let help = help_of(call.sub);
            for (line, flag) in call.flags() {
                if !mentions(help, flag) {
                    problems.push(format!(
                        "{}:{line}: `flyby {}` has no flag {flag} (not in `flyby {} --help`)",
                        f.rel, call.sub, call.sub
                    ));
                    continue;
                }
                let (Some(values), Some(value)) = (possible_values(help, flag), call.value_of(flag)) else {
                    continue;
                };
                if !values.iter().any(|v| v == value) {
                    problems.push(format!(
                        "{}:{line}: `flyby {} {flag} {value}`: {value} is not one of {values:?}",
                        f.rel, call.sub
                    ));
                }
            }
        }
        let subs: BTreeSet<&str> = calls.iter().map(|c| c.sub).collect();
        let subs: Vec<&str> = if subs.is_empty() {
            SUBCOMMANDS.to_vec()
        } else {
            subs.into_iter().collect()
        };
        for (line, var) in env_names(&f.text) {
            if !subs.iter().any(|s| mentions(help_of(s), &var)) {
                problems.push(format!(
                    "{}:{line}: {var} is not an environment variable that `flyby {}` documents \
                     (not in its --help)",
                    f.rel,
                    subs.join("` or `flyby ")
                ));
            }
        }
    }
    for (prefix, sub) in EXPECTED {
        if !files
            .iter()
            .any(|f| f.rel.starts_with(prefix) && invocations(&f.text).iter().any(|c| c.sub == sub))
        {
            problems.push(format!(
                "no `flyby {sub}` found under {prefix}: the extraction missed it or the file lost it"
            ));
        }
    }
    problems
}

// ---------------------------------------------------------------- YAML documents

/// The `---`-separated documents of the Kubernetes manifests: (file, first line, lines).
fn k8s_docs(files: &[DeployFile]) -> Vec<(String, usize, Vec<&str>)> {
    let mut docs = Vec::new();
    for f in files
        .iter()
        .filter(|f| f.rel.starts_with("deploy/k8s/") && f.rel.ends_with(".yaml"))
    {
        let mut first = 1;
        let mut current = Vec::new();
        for (i, line) in f.text.lines().enumerate() {
            if line.trim_end() == "---" {
                docs.push((f.rel.clone(), first, std::mem::take(&mut current)));
                first = i + 2;
            } else {
                current.push(line);
            }
        }
        docs.push((f.rel.clone(), first, current));
    }
    docs
}

/// The value of the first `key: value` line of a document at `indent` spaces.
fn field<'a>(doc: &[&'a str], key: &str, at: usize) -> Option<&'a str> {
    doc.iter().find_map(|l| {
        (indent(l) == at)
            .then(|| l.trim_start().strip_prefix(key)?.strip_prefix(':'))
            .flatten()
            .map(|v| v.trim().trim_matches('"'))
    })
}

/// The lines below line `i` that are indented deeper than it (its YAML block).
fn block<'a>(doc: &[&'a str], i: usize) -> Vec<&'a str> {
    let at = indent(doc[i]);
    doc[i + 1..]
        .iter()
        .copied()
        .filter(|l| !l.trim().is_empty())
        .take_while(|l| indent(l) > at)
        .collect()
}

/// `key: value` pairs anywhere in the lines, values unquoted.
fn values<'a>(lines: &[&'a str], key: &str) -> Vec<&'a str> {
    let with_colon = format!("{key}:");
    lines
        .iter()
        .filter_map(|l| {
            let t = l.trim_start();
            t.strip_prefix("- ").unwrap_or(t).strip_prefix(&with_colon)
        })
        .map(|v| v.trim().trim_matches('"'))
        .collect()
}

fn doc_invocations(doc: &[&str]) -> Vec<Invocation> {
    invocations(&doc.join("\n"))
}

/// A Deployment that runs `sub`, with its file.
fn deployment<'a>(docs: &'a [(String, usize, Vec<&'a str>)], sub: &str) -> (&'a str, &'a [&'a str]) {
    let found: Vec<_> = docs
        .iter()
        .filter(|(_, _, d)| field(d, "kind", 0) == Some("Deployment"))
        .filter(|(_, _, d)| doc_invocations(d).iter().any(|c| c.sub == sub))
        .collect();
    assert_eq!(
        found.len(),
        1,
        "one Deployment under deploy/k8s runs `flyby {sub}`"
    );
    (found[0].0.as_str(), found[0].2.as_slice())
}

// ---------------------------------------------------------------- the checks

#[test]
fn deploy_files_name_only_the_binarys_flags_and_environment() {
    let helps: Vec<(&'static str, String)> = SUBCOMMANDS.iter().map(|s| (*s, help(s))).collect();
    let problems = problems(&deploy_files(), &helps);
    assert!(
        problems.is_empty(),
        "deploy/ and the binary disagree:\n{}",
        problems.join("\n")
    );
}

#[test]
fn kubernetes_probes_get_livez_and_readyz() {
    let files = deploy_files();
    let docs = k8s_docs(&files);
    let mut probes = 0;
    for (rel, first, doc) in &docs {
        for (i, line) in doc.iter().enumerate() {
            let t = line.trim();
            // Liveness must not touch the database (a slow disk would get the pod killed);
            // readiness says whether the server takes work.
            let want = match t {
                "livenessProbe:" => "/livez",
                "readinessProbe:" | "startupProbe:" => "/readyz",
                _ => continue,
            };
            probes += 1;
            let paths = values(&block(doc, i), "path");
            assert_eq!(
                paths,
                [want],
                "{rel}:{}: {t} must be an httpGet of {want}",
                first + i
            );
        }
    }
    let (rel, server) = deployment(&docs, "serve");
    for probe in ["livenessProbe:", "readinessProbe:"] {
        assert!(
            server.iter().any(|l| l.trim() == probe),
            "{rel}: the server has no {probe}"
        );
    }
    assert!(probes >= 2, "probes found: {probes}");
}

#[test]
fn kubernetes_server_is_one_replica_with_its_database_on_the_claim() {
    let files = deploy_files();
    let docs = k8s_docs(&files);
    let (rel, doc) = deployment(&docs, "serve");
    assert_eq!(
        values(doc, "replicas"),
        ["1"],
        "{rel}: the single SQLite writer runs one replica"
    );
    let strategy = doc
        .iter()
        .position(|l| l.trim() == "strategy:")
        .unwrap_or_else(|| panic!("{rel}: no strategy"));
    assert_eq!(
        values(&block(doc, strategy), "type"),
        ["Recreate"],
        "{rel}: strategy Recreate, so two servers never share the database"
    );
    let serve = doc_invocations(doc)
        .into_iter()
        .find(|c| c.sub == "serve")
        .unwrap();
    let db = serve
        .value_of("--db")
        .unwrap_or_else(|| panic!("{rel}: serve without --db"));
    let dir = Path::new(db).parent().unwrap().to_str().unwrap();
    // The volumeMount of that directory (its -wal and -shm files live beside the db) names a
    // volume that is a PersistentVolumeClaim declared in deploy/k8s.
    let mount = doc
        .iter()
        .position(|l| values(&[*l], "mountPath") == [dir])
        .unwrap_or_else(|| panic!("{rel}: nothing is mounted at {dir}, the directory of --db {db}"));
    let item = (0..=mount)
        .rev()
        .find(|&k| doc[k].trim_start().starts_with("- "))
        .unwrap();
    let mut item_lines = vec![doc[item]];
    item_lines.extend(block(doc, item));
    let name = values(&item_lines, "name");
    assert_eq!(name.len(), 1, "{rel}: the mount of {dir} has one name");
    let volume = doc
        .iter()
        .enumerate()
        .filter(|(k, l)| values(&[*l], "name") == name && *k != item)
        .find_map(|(k, _)| values(&block(doc, k), "claimName").first().copied())
        .unwrap_or_else(|| panic!("{rel}: volume {} is not a persistentVolumeClaim", name[0]));
    assert!(
        docs.iter()
            .any(|(_, _, d)| field(d, "kind", 0) == Some("PersistentVolumeClaim")
                && values(d, "name").first() == Some(&volume)),
        "{rel}: claim {volume} is not declared under deploy/k8s"
    );
}

#[test]
fn kubernetes_workers_get_a_gpu_and_reach_the_service() {
    let files = deploy_files();
    let docs = k8s_docs(&files);
    let (rel, doc) = deployment(&docs, "worker");
    let gpus = values(doc, "nvidia.com/gpu");
    assert!(
        !gpus.is_empty() && gpus.iter().all(|n| n.parse::<u32>().is_ok_and(|n| n >= 1)),
        "{rel}: each worker requests nvidia.com/gpu (found {gpus:?})"
    );
    let at = doc
        .iter()
        .position(|l| values(&[*l], "name") == ["FLYBY_SERVER"])
        .unwrap_or_else(|| panic!("{rel}: no FLYBY_SERVER in the worker's env"));
    let url = values(&block(doc, at), "value");
    let url = url
        .first()
        .unwrap_or_else(|| panic!("{rel}: FLYBY_SERVER has no value"));
    let host_port = url.strip_prefix("http://").unwrap_or(url).trim_end_matches('/');
    let (host, port) = host_port.split_once(':').unwrap_or((host_port, "80"));
    let host = host.split('.').next().unwrap();
    let service = docs
        .iter()
        .find(|(_, _, d)| field(d, "kind", 0) == Some("Service") && values(d, "name").first() == Some(&host))
        .unwrap_or_else(|| panic!("{rel}: FLYBY_SERVER {url} names no Service in deploy/k8s"));
    assert!(
        values(&service.2, "port").contains(&port),
        "{rel}: FLYBY_SERVER {url}: Service {host} has no port {port}"
    );
}

/// Seconds of a systemd time span such as `180`, `180s`, `3min`, `2min 30s`.
fn systemd_seconds(span: &str) -> u64 {
    let mut total = 0;
    for part in span.split_whitespace() {
        let digits = part.find(|c: char| !c.is_ascii_digit()).unwrap_or(part.len());
        let n: u64 = part[..digits]
            .parse()
            .unwrap_or_else(|_| panic!("time span {span}"));
        total += n * match &part[digits..] {
            "" | "s" | "sec" => 1,
            "m" | "min" => 60,
            "h" => 3600,
            u => panic!("time span {span}: unit {u}"),
        };
    }
    total
}

/// How long each file lets a stopping worker run before it is killed: TimeoutStopSec=,
/// terminationGracePeriodSeconds:, and the lead of `#SBATCH --signal=...TERM@N` on the time
/// limit.
fn stop_allowances(text: &str) -> Vec<(usize, u64)> {
    let mut found = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        let n = if let Some(v) = t.strip_prefix("TimeoutStopSec=") {
            Some(systemd_seconds(v))
        } else if let Some(v) = t.strip_prefix("terminationGracePeriodSeconds:") {
            Some(v.trim().parse().unwrap())
        } else if let Some(v) = t.strip_prefix("#SBATCH --signal=") {
            v.split_once('@').map(|(_, n)| n.trim().parse().unwrap())
        } else {
            None
        };
        found.extend(n.map(|n| (i + 1, n)));
    }
    found
}

#[test]
fn stopping_workers_get_longer_than_their_grace() {
    let mut checked = 0;
    for f in deploy_files() {
        if f.rel.ends_with("Dockerfile") {
            continue;
        }
        for call in invocations(&f.text).iter().filter(|c| c.sub == "worker") {
            let grace = call.grace_s();
            let allowances = stop_allowances(&f.text);
            assert!(
                !allowances.is_empty(),
                "{}:{}: a worker with no stop timeout (TimeoutStopSec=, \
                 terminationGracePeriodSeconds:, #SBATCH --signal=TERM@N)",
                f.rel,
                call.line
            );
            for (line, secs) in allowances {
                assert!(
                    secs > grace,
                    "{}:{line}: {secs} s to stop is not more than the worker's --grace-s {grace}",
                    f.rel
                );
            }
            checked += 1;
        }
    }
    assert!(checked >= 3, "worker invocations checked: {checked}");
}

// ---------------------------------------------------------------- the extraction itself

const SERVE_HELP: &str = "Run the server\n\nReads FLYBY_USER_TOKEN and FLYBY_LOG.\n\nOptions:\n      \
    --listen <ADDR>\n          Address\n\n          [default: 127.0.0.1:8080]\n      \
    --db <PATH>\n          Database\n      \
    --log-format <FORMAT>\n          Log lines\n\n          [env: FLYBY_LOG_FORMAT=]\n          \
    [possible values: text, json]\n  \
    -h, --help\n          Print help\n";

const WORKER_HELP: &str = "Run a worker\n\nOptions:\n      \
    --server <URL>\n          [env: FLYBY_SERVER=]\n      \
    --backend <BACKEND>\n          Possible values:\n          - cpu:  CPU\n          - auto: pick\n      \
    --grace-s <SECONDS>\n          [default: 120]\n";

fn one(rel: &str, text: &str) -> Vec<String> {
    let files = [DeployFile {
        rel: rel.to_string(),
        text: text.to_string(),
    }];
    let helps = [
        ("serve", SERVE_HELP.to_string()),
        ("worker", WORKER_HELP.to_string()),
    ];
    problems(&files, &helps)
        .into_iter()
        .filter(|p| !p.starts_with("no `flyby"))
        .collect()
}

#[test]
fn extraction_reads_every_form_and_names_file_and_flag() {
    let cases = [
        (
            "deploy/systemd/x.service",
            "[Service]\nExecStart=/usr/local/bin/flyby serve --listen a --dbb x\n",
        ),
        (
            "deploy/systemd/y.service",
            "ExecStart=-flyby serve --db=x --dbb=y\n",
        ),
        (
            "deploy/k8s/a.yaml",
            "spec:\n  args:\n    - serve\n    - --dbb\n    - x\n",
        ),
        (
            "deploy/k8s/b.yaml",
            "      args:\n      - serve\n      - \"--dbb\"\n",
        ),
        (
            "deploy/k8s/c.yaml",
            "  command: [\"flyby\", \"serve\",\n    \"--dbb\", \"x\"]\n",
        ),
        ("deploy/k8s/d.yaml", "  - args: [serve, --dbb]\n"),
        (
            "deploy/slurm/w.sbatch",
            "srun --ntasks=2 \\\n  flyby worker --server \"$S\" \\\n  --dbb 1 &\n",
        ),
        (
            "deploy/Dockerfile",
            "ENTRYPOINT [\"flyby\"]\nCMD [\"serve\", \"--dbb\", \"x\"]\n",
        ),
        (
            "deploy/Dockerfile",
            "#   docker run -e X \\\n#     flyby:latest serve --dbb 1\n",
        ),
    ];
    for (rel, text) in cases {
        let found = one(rel, text);
        assert_eq!(found.len(), 1, "{rel}: {text:?} gave {found:?}");
        assert!(
            found[0].starts_with(&format!("{rel}:")) && found[0].contains("has no flag --dbb"),
            "{rel}: {found:?}"
        );
    }
    // What follows the command is not its flag; a flag's prefix is not the flag.
    assert!(one("deploy/x.sh", "flyby serve --db x && other --dbb\n").is_empty());
    assert_eq!(one("deploy/x.sh", "flyby serve --d x\n").len(), 1);
    // Things that are not a flyby invocation.
    assert!(
        one(
            "deploy/x.sh",
            "kubectl -n flyby scale --replicas=3\nflyby-server --dbb\n"
        )
        .is_empty()
    );
}

#[test]
fn extraction_checks_values_and_environment_names() {
    let found = one("deploy/x.service", "ExecStart=flyby serve --log-format yaml\n");
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(
        found[0].contains("yaml is not one of [\"text\", \"json\"]"),
        "{found:?}"
    );
    let found = one(
        "deploy/x.service",
        "ExecStart=flyby worker --backend cuda --server u\n",
    );
    assert!(
        found.len() == 1 && found[0].contains("cuda is not one of"),
        "{found:?}"
    );
    assert!(one("deploy/x.service", "ExecStart=flyby worker --backend=auto\n").is_empty());

    // A variable is checked against the help of the subcommand its file runs.
    assert!(
        one(
            "deploy/s.service",
            "Environment=FLYBY_LOG=info\nExecStart=flyby serve\n"
        )
        .is_empty()
    );
    let found = one(
        "deploy/w.service",
        "Environment=FLYBY_LOG=info\nExecStart=flyby worker\n",
    );
    assert!(
        found.len() == 1 && found[0].starts_with("deploy/w.service:1: FLYBY_LOG "),
        "{found:?}"
    );
    // Whole names only: FLYBY_LOG_FORMAT does not document FLYBY_LOG_FMT or FLYBY_LOG.
    let found = one(
        "deploy/s.yaml",
        "- name: FLYBY_LOG_FMT\n  value: ${FLYBY_SERVER:-x}\n",
    );
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].contains("FLYBY_LOG_FMT"), "{found:?}");
    assert_eq!(
        env_names("a=$FLYBY_X b=${FLYBY_Y_Z:-} XFLYBY_NO FLYBY_"),
        [(1, "FLYBY_X".to_string()), (1, "FLYBY_Y_Z".to_string())]
    );
}

#[test]
fn time_spans_and_allowances_parse() {
    assert_eq!(systemd_seconds("180s"), 180);
    assert_eq!(systemd_seconds("2min 30s"), 150);
    assert_eq!(
        stop_allowances(
            "TimeoutStopSec=3min\n  terminationGracePeriodSeconds: 90\n#SBATCH --signal=B:TERM@200\n"
        ),
        [(1, 180), (2, 90), (3, 200)]
    );
}
