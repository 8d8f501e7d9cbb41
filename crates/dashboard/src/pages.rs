//! The pages: what each reads from the store (through flyby-study's reports) and how it draws
//! it. Every number shown is a report's; the pages only arrange them.

use std::collections::{BTreeMap, HashMap, HashSet};

use flyby_api::{ApiError, CandidateInfo, ParetoExport, StudyShow, StudyStatus};
use flyby_store::{Store, StudyRow, WorkerOverview};
use flyby_study::StudyError;
use maud::{DOCTYPE, Markup, html};

use crate::auth::Viewer;
use crate::format::{num, query, span, time};
use crate::plots::{self, Point, label};

/// Who looks, and what their forms carry.
pub(crate) struct Ctx {
    pub viewer: Viewer,
    pub csrf: String,
    pub read_only: bool,
}

/// Candidates in one page of the table.
pub(crate) const PAGE_ROWS: usize = 50;
/// Grey lines drawn at most in the parallel coordinates (every k-th feasible candidate past
/// it; the front is always drawn).
pub(crate) const PARALLEL_LINES: usize = 1_500;
/// Studies listed at most.
pub(crate) const MAX_STUDIES: u32 = 500;

fn unit_of(objective: &str) -> &'static str {
    flyby_codesign::ObjectiveKind::from_name(objective).map_or("", |k| k.unit())
}

fn layout(ctx: Option<&Ctx>, title: &str, live: Option<(String, &str)>, body: Markup) -> Markup {
    html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { (title) " · FlyBy" }
                link rel="icon" href="/favicon.ico" type="image/svg+xml";
                link rel="stylesheet" href="/assets/flyby.css";
                script src="/assets/flyby.js" defer {}
            }
            body {
                header .top {
                    a .brand href="/" { "FlyBy" }
                    @if let Some(c) = ctx {
                        nav #nav {
                            a href="/" { "Studies" }
                            a href="/workers" { "Workers" }
                            span .who { (c.viewer.name) @if c.read_only { " · read-only" } }
                            form #logout method="post" action="/logout" {
                                input type="hidden" name="csrf" value=(c.csrf);
                                button type="submit" { "Log out" }
                            }
                        }
                    }
                }
                @if let Some((url, stamp)) = live {
                    main data-live=(url) data-stamp=(stamp) { (body) }
                } @else {
                    main { (body) }
                }
            }
        }
    }
}

pub(crate) fn error_page(ctx: Option<&Ctx>, title: &str, message: &str) -> Markup {
    layout(
        ctx,
        title,
        None,
        html! {
            h1 { (title) }
            p .message { (message) }
            p { a href="/" { "Back to the studies" } }
        },
    )
}

pub(crate) fn login(error: Option<&str>, read_only: bool) -> Markup {
    layout(
        None,
        "Log in",
        None,
        html! {
            h1 { "Log in" }
            form #login .card method="post" action="/login" {
                label for="token" {
                    @if read_only { "The login token `flyby dashboard` printed" } @else { "Your user token" }
                }
                input #token type="password" name="token" autocomplete="current-password" required;
                button #login-submit type="submit" { "Log in" }
                @if let Some(e) = error { p #login-error .error role="alert" { (e) } }
            }
        },
    )
}

// ----- studies -----

/// One study on the studies page.
pub(crate) struct StudyEntry {
    pub row: StudyRow,
    pub by_status: BTreeMap<String, u64>,
    pub hypervolume: Option<f64>,
}

impl StudyEntry {
    fn count(&self, s: &str) -> u64 {
        self.by_status.get(s).copied().unwrap_or(0)
    }

    /// Candidates the study will have at its budget.
    fn total(&self) -> u64 {
        u64::from(self.row.population) * u64::from(self.row.generations)
    }

    /// Time left at the rate so far (running studies with a finished candidate).
    fn eta_ms(&self, now: i64) -> Option<i64> {
        let done = self.row.candidates_evaluated;
        if self.row.status != flyby_store::StudyStatus::Running || done == 0 {
            return None;
        }
        let per = (now - self.row.created_at).max(0) as f64 / done as f64;
        Some((per * self.total().saturating_sub(done) as f64) as i64)
    }
}

pub(crate) struct StudiesData {
    pub studies: Vec<StudyEntry>,
    pub more: bool,
}

impl StudiesData {
    pub(crate) async fn load(store: &Store, viewer: &Viewer) -> Result<StudiesData, StudyError> {
        let owner = (!viewer.admin).then_some(viewer.name.as_str());
        let list = flyby_study::report::list_page(store, owner, None, MAX_STUDIES).await?;
        let mut studies = Vec::with_capacity(list.studies.len());
        for s in list.studies.iter().rev() {
            let row = store.study(s.id).await?;
            let summary = store.candidate_summary(s.id, 0).await?;
            let hypervolume = store
                .generations(s.id)
                .await?
                .iter()
                .rev()
                .find_map(|g| g.hypervolume);
            studies.push(StudyEntry {
                row,
                by_status: summary.by_status.into_iter().collect(),
                hypervolume,
            });
        }
        Ok(StudiesData {
            studies,
            more: list.next_cursor.is_some(),
        })
    }
}

/// A submitted file the API refused: shown again with the error beside it.
pub(crate) struct SubmitState {
    pub text: String,
    pub error: ApiError,
}

fn api_error(id: &str, e: &ApiError) -> Markup {
    html! {
        div #(id) .error role="alert" {
            strong data-code=(e.code.to_string()) { (e.code.to_string()) }
            @if let Some(f) = &e.field { " in " code data-field=(f) { (f) } }
            ": " span .message { (e.message) }
        }
    }
}

fn status_badge(s: &str) -> Markup {
    html! { span class=(format!("badge {s}")) { (s) } }
}

pub(crate) fn studies(ctx: &Ctx, data: &StudiesData, submit: Option<&SubmitState>, stamp: &str) -> Markup {
    let now = flyby_study::now_ms();
    let body = html! {
        h1 { "Studies" }
        section #studies-section data-live-region {
            @if data.studies.is_empty() {
                p .empty { "No studies yet." }
            } @else {
                div .scroll {
                    table #studies {
                        thead { tr {
                            th { "Id" } th { "Name" } th { "Owner" } th { "Status" } th { "Progress" }
                            th { "Hypervolume" } th { "Started" } th { "Updated" } th {}
                        } }
                        tbody {
                            @for s in &data.studies {
                                @let status = s.row.status.to_string();
                                tr data-study=(s.row.id) {
                                    td { a href=(format!("/studies/{}", s.row.id)) { (s.row.id) } }
                                    td { a href=(format!("/studies/{}", s.row.id)) { (s.row.name) } }
                                    td { (s.row.owner.as_deref().unwrap_or("—")) }
                                    td .status { (status_badge(&status)) }
                                    td .progress {
                                        progress max=(s.total().max(1)) value=(s.row.candidates_evaluated) {}
                                        div .small {
                                            "gen " (s.row.generations_completed) "/" (s.row.generations) " · "
                                            (s.row.candidates_evaluated) " done, " (s.count("running")) " running, "
                                            (s.count("queued")) " queued"
                                            @if let Some(eta) = s.eta_ms(now) { " · ETA " (span(eta)) }
                                        }
                                    }
                                    td { (s.hypervolume.map_or("—".to_string(), num)) }
                                    td .small { (time(s.row.created_at)) }
                                    td .small { (time(s.row.updated_at)) }
                                    td {
                                        @if s.row.status == flyby_store::StudyStatus::Running && !ctx.read_only {
                                            form .cancel data-study=(s.row.id) method="post" action=(format!("/studies/{}/cancel", s.row.id)) {
                                                input type="hidden" name="csrf" value=(ctx.csrf);
                                                button type="submit" .danger { "Cancel" }
                                            }
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
                @if data.more { p .small { "Showing the newest " (MAX_STUDIES) " studies." } }
            }
        }
        @if !ctx.read_only {
            section .card {
                h2 { "Submit a study" }
                form #submit method="post" action="/studies" {
                    input type="hidden" name="csrf" value=(ctx.csrf);
                    label for="study-file" { "Study file (TOML)" }
                    input #study-file type="file" accept=".toml,text/plain";
                    textarea #study-text name="study" rows="12" spellcheck="false"
                        placeholder="name = \"my-study\"\n[search]\npopulation = 8\n…" {
                        (submit.map_or("", |s| s.text.as_str()))
                    }
                    button #submit-study type="submit" { "Submit" }
                    @if let Some(s) = submit { (api_error("submit-error", &s.error)) }
                }
            }
        }
    };
    layout(Some(ctx), "Studies", Some(("/live".into(), stamp)), body)
}

// ----- one study -----

pub(crate) struct StudyData {
    pub show: StudyShow,
    pub pareto: ParetoExport,
    pub candidates: Vec<CandidateInfo>,
}

impl StudyData {
    /// One read of the study's candidates (`report::study_page`).
    pub(crate) async fn load(store: &Store, id: i64) -> Result<StudyData, StudyError> {
        let p = flyby_study::report::study_page(store, id).await?;
        Ok(StudyData {
            show: p.show,
            pareto: p.pareto,
            candidates: p.candidates,
        })
    }

    fn objective_names(&self) -> Vec<String> {
        self.show.objectives.iter().map(|o| o.name.clone()).collect()
    }

    /// The genome's numeric genes, in the genome's own order.
    fn genes(&self) -> Vec<String> {
        self.candidates
            .iter()
            .find_map(|c| c.genome.as_object())
            .map(|m| {
                m.iter()
                    .filter(|(_, v)| v.is_number())
                    .map(|(k, _)| k.clone())
                    .collect()
            })
            .unwrap_or_default()
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Dir {
    Asc,
    Desc,
}

/// What the study page shows: the scatter's axes and the table's sort, filter and page.
pub(crate) struct StudyView {
    x: String,
    y: String,
    sort: String,
    dir: Dir,
    status: Option<String>,
    generation: Option<u32>,
    front_only: bool,
    page: usize,
}

const STATUSES: [&str; 6] = [
    "queued",
    "running",
    "evaluated",
    "infeasible",
    "failed",
    "cancelled",
];
const QUERY_KEYS: [&str; 8] = ["x", "y", "sort", "dir", "status", "generation", "front", "page"];

impl StudyView {
    /// The view a query asks for; a key or value that breaks its rule is named.
    pub(crate) fn parse(q: &HashMap<String, String>, data: &StudyData) -> Result<StudyView, String> {
        if let Some(k) = q.keys().find(|k| !QUERY_KEYS.contains(&k.as_str())) {
            return Err(format!(
                "`{k}`: unknown parameter (known: {})",
                QUERY_KEYS.join(", ")
            ));
        }
        let objectives = data.objective_names();
        let pick = |key: &str, default: usize| -> Result<String, String> {
            match q.get(key).filter(|v| !v.is_empty()) {
                Some(v) if objectives.contains(v) => Ok(v.clone()),
                Some(v) => Err(format!(
                    "`{key}`: {v:?} is not an objective of this study (one of {})",
                    objectives.join(", ")
                )),
                None => Ok(objectives
                    .get(default.min(objectives.len().saturating_sub(1)))
                    .cloned()
                    .unwrap_or_default()),
            }
        };
        let mut sorts: Vec<String> = ["id", "generation", "status", "rank", "env_steps"]
            .into_iter()
            .map(String::from)
            .collect();
        sorts.extend(objectives.iter().cloned());
        let sort = match q.get("sort").filter(|v| !v.is_empty()) {
            Some(v) if sorts.contains(v) => v.clone(),
            Some(v) => {
                return Err(format!(
                    "`sort`: {v:?} is not a column (one of {})",
                    sorts.join(", ")
                ));
            }
            None => "id".into(),
        };
        let dir = match q.get("dir").map(String::as_str) {
            None | Some("") | Some("asc") => Dir::Asc,
            Some("desc") => Dir::Desc,
            Some(v) => return Err(format!("`dir`: {v:?} must be asc or desc")),
        };
        let status = match q.get("status").filter(|v| !v.is_empty()) {
            Some(v) if STATUSES.contains(&v.as_str()) => Some(v.clone()),
            Some(v) => return Err(format!("`status`: {v:?} is not one of {}", STATUSES.join(", "))),
            None => None,
        };
        let generation = match q.get("generation").filter(|v| !v.is_empty()) {
            Some(v) => Some(
                v.parse::<u32>()
                    .map_err(|_| format!("`generation`: {v:?} must be an integer >= 0"))?,
            ),
            None => None,
        };
        let front_only = match q.get("front").map(String::as_str) {
            None | Some("") | Some("0") => false,
            Some("1") | Some("on") => true,
            Some(v) => return Err(format!("`front`: {v:?} must be 1 or 0")),
        };
        let page = match q.get("page").filter(|v| !v.is_empty()) {
            Some(v) => v
                .parse::<usize>()
                .ok()
                .filter(|p| *p >= 1)
                .ok_or_else(|| format!("`page`: {v:?} must be an integer >= 1"))?,
            None => 1,
        };
        Ok(StudyView {
            x: pick("x", 0)?,
            y: pick("y", 1)?,
            sort,
            dir,
            status,
            generation,
            front_only,
            page,
        })
    }

    /// This view's query with some keys replaced.
    fn with(&self, changes: &[(&str, String)]) -> String {
        let mut pairs: Vec<(&str, String)> = vec![("x", self.x.clone()), ("y", self.y.clone())];
        if self.sort != "id" {
            pairs.push(("sort", self.sort.clone()));
        }
        if self.dir == Dir::Desc {
            pairs.push(("dir", "desc".into()));
        }
        if let Some(s) = &self.status {
            pairs.push(("status", s.clone()));
        }
        if let Some(g) = self.generation {
            pairs.push(("generation", g.to_string()));
        }
        if self.front_only {
            pairs.push(("front", "1".into()));
        }
        if self.page > 1 {
            pairs.push(("page", self.page.to_string()));
        }
        for (k, v) in changes {
            pairs.retain(|(p, _)| p != k);
            if !v.is_empty() {
                pairs.push((k, v.clone()));
            }
        }
        query(&pairs)
    }
}

fn objective(c: &CandidateInfo, name: &str) -> Option<f64> {
    c.objectives.as_ref().and_then(|o| o.get(name)).copied()
}

fn tip(c: &CandidateInfo, names: &[String]) -> String {
    let mut s = format!("candidate {} (generation {})", c.id, c.generation);
    for n in names {
        if let Some(v) = objective(c, n) {
            s.push_str(&format!("\n{n}: {}", num(v)));
        }
    }
    s
}

fn sort_key(c: &CandidateInfo, key: &str) -> (u8, f64, String) {
    // missing values last, whatever the direction
    let v = match key {
        "id" => Some(c.id as f64),
        "generation" => Some(f64::from(c.generation)),
        "rank" => c.rank.map(f64::from),
        "env_steps" => c.env_steps.map(|v| v as f64),
        "status" => return (0, 0.0, c.status.clone()),
        k => objective(c, k),
    };
    match v {
        Some(v) => (0, v, String::new()),
        None => (1, 0.0, String::new()),
    }
}

pub(crate) fn study(ctx: &Ctx, data: &StudyData, view: &StudyView, stamp: &str) -> Markup {
    let s = &data.show;
    let names = data.objective_names();
    let front: HashSet<i64> = data.pareto.front.iter().map(|m| m.candidate).collect();
    let running = s.status == StudyStatus::Running;
    let count = |k: &str| s.candidates.get(k).copied().unwrap_or(0);
    let total = u64::from(s.population) * u64::from(s.generations);
    let now = flyby_study::now_ms();
    let eta = (running && s.candidates_evaluated > 0).then(|| {
        let per = (now - s.created_at).max(0) as f64 / s.candidates_evaluated as f64;
        (per * total.saturating_sub(s.candidates_evaluated) as f64) as i64
    });
    let hv_now = s.generation_log.iter().rev().find_map(|g| g.hypervolume);

    // the scatter
    let mut points = plots::Points {
        infeasible: Vec::new(),
        others: Vec::new(),
        front: Vec::new(),
    };
    let feasible: Vec<&CandidateInfo> = data.candidates.iter().filter(|c| c.feasible).collect();
    for c in data.candidates.iter().filter(|c| c.status == "evaluated") {
        let (Some(x), Some(y)) = (objective(c, &view.x), objective(c, &view.y)) else {
            continue;
        };
        let p = Point {
            x,
            y,
            candidate: c.id,
            tip: tip(c, &names),
        };
        if !c.feasible {
            points.infeasible.push(p);
        } else if front.contains(&c.id) {
            points.front.push(p);
        } else {
            points.others.push(p);
        }
    }
    let dir_of = |n: &str| {
        s.objectives.iter().find(|o| o.name == n).map_or("", |o| {
            if o.direction == "maximize" {
                "↑ better"
            } else {
                "↓ better"
            }
        })
    };
    let axis = |n: &str| format!("{} {}", label(n, unit_of(n)), dir_of(n));

    // parallel coordinates: genes then objectives
    let genes = data.genes();
    let mut columns: Vec<String> = genes.clone();
    columns.extend(names.iter().cloned());
    let row_of = |c: &CandidateInfo| -> Option<Vec<f64>> {
        let g = c.genome.as_object()?;
        let mut r = Vec::with_capacity(columns.len());
        for k in &genes {
            r.push(g.get(k)?.as_f64()?);
        }
        for n in &names {
            r.push(objective(c, n)?);
        }
        Some(r)
    };
    let stride = (feasible.len() / PARALLEL_LINES).max(1);
    let grey: Vec<Vec<f64>> = feasible
        .iter()
        .filter(|c| !front.contains(&c.id))
        .step_by(stride)
        .filter_map(|c| row_of(c))
        .collect();
    let coloured: Vec<Vec<f64>> = feasible
        .iter()
        .filter(|c| front.contains(&c.id))
        .filter_map(|c| row_of(c))
        .collect();

    // the table
    let mut rows: Vec<&CandidateInfo> = data
        .candidates
        .iter()
        .filter(|c| view.status.as_ref().is_none_or(|st| &c.status == st))
        .filter(|c| view.generation.is_none_or(|g| c.generation == g))
        .filter(|c| !view.front_only || front.contains(&c.id))
        .collect();
    rows.sort_by(|a, b| {
        let (ka, kb) = (sort_key(a, &view.sort), sort_key(b, &view.sort));
        let ord = ka.0.cmp(&kb.0).then_with(|| {
            let o = ka.1.total_cmp(&kb.1).then_with(|| ka.2.cmp(&kb.2));
            if view.dir == Dir::Desc { o.reverse() } else { o }
        });
        ord.then(a.id.cmp(&b.id))
    });
    let pages = rows.len().div_ceil(PAGE_ROWS).max(1);
    let page = view.page.min(pages);
    let shown = &rows[((page - 1) * PAGE_ROWS).min(rows.len())..(page * PAGE_ROWS).min(rows.len())];
    let base = format!("/studies/{}", s.id);
    let header = |key: &str, title: &str| -> Markup {
        let next = if view.sort == key && view.dir == Dir::Asc {
            "desc"
        } else {
            "asc"
        };
        let mark = if view.sort == key {
            if view.dir == Dir::Asc { " ▲" } else { " ▼" }
        } else {
            ""
        };
        html! {
            th { a href=(format!("{base}?{}#candidates-section", view.with(&[("sort", key.to_string()), ("dir", next.to_string()), ("page", String::new())]))) { (title) (mark) } }
        }
    };

    let body = html! {
        p .crumbs { a href="/" { "Studies" } " / study " (s.id) }
        h1 { (s.name) }
        section #summary data-live-region {
            div .facts {
                span { "status " span #status class=(format!("badge {}", s.status)) { (s.status.to_string()) } }
                span { "owner " (s.owner.as_deref().unwrap_or("—")) }
                span { "task " (s.task) }
                span { "seed " (s.seed) }
                span { "started " (time(s.created_at)) }
                span { "updated " (time(s.updated_at)) }
            }
            @if let Some(r) = &s.failure_reason { p .error { (r) } }
            div #progress data-generations-completed=(s.generations_completed) data-candidates-finished=(s.candidates_evaluated) {
                progress max=(total.max(1)) value=(s.candidates_evaluated) {}
                p {
                    "Generation " strong { (s.generations_completed) } " of " (s.generations)
                    " · candidates finished " strong { (s.candidates_evaluated) } " of " (total)
                    " · running " (count("running")) " · queued " (count("queued"))
                    " · infeasible " (count("infeasible")) " · failed " (count("failed"))
                    @if let Some(e) = eta { " · ETA " (span(e)) }
                }
                p {
                    "Hypervolume now " strong { (hv_now.map_or("—".to_string(), num)) }
                    " · environment steps " (s.env_steps_total)
                    " · warm starts: " (s.inherit) " (" (s.inherited) " inherited)"
                    @if let Some(r) = &s.racing {
                        " · racing at " (r.rungs.iter().map(|v| format!("{:.0} %", v * 100.0)).collect::<Vec<_>>().join(", ")) " of the budget, keeping " (format!("{:.0} %", r.keep * 100.0))
                    }
                }
            }
            div .actions {
                a #export-csv .button href=(format!("{base}/pareto.csv")) { "Front as CSV" }
                a #export-json .button href=(format!("{base}/pareto.json")) { "Front as JSON" }
                @if running && !ctx.read_only {
                    form #cancel method="post" action=(format!("{base}/cancel")) {
                        input type="hidden" name="csrf" value=(ctx.csrf);
                        button #cancel-study type="submit" .danger { "Cancel study" }
                    }
                }
            }
        }
        section #front-section .card data-live-region {
            h2 { "Pareto front" }
            form #axes method="get" action=(base) {
                label { "x " select name="x" { @for n in &names { option value=(n) selected[*n == view.x] { (n) } } } }
                label { "y " select name="y" { @for n in &names { option value=(n) selected[*n == view.y] { (n) } } } }
                button type="submit" { "Plot" }
            }
            p .small {
                (points.front.len()) " front members (orange), " (points.others.len()) " other feasible candidates (grey)"
                @if !points.infeasible.is_empty() { ", " (points.infeasible.len()) " evaluated but not feasible (hollow)" }
                ". "
                "Hover a point to see it, click to open it."
            }
            (plots::scatter("front", &points, &axis(&view.x), &axis(&view.y), names.len() == 2))
        }
        section #hv-section .card data-live-region {
            h2 { "Hypervolume by generation" }
            @let hv: Vec<(f64, f64)> = s.generation_log.iter().filter_map(|g| g.hypervolume.map(|h| (f64::from(g.generation), h))).collect();
            @if hv.is_empty() {
                p .empty { "No generation has finished yet." }
            } @else {
                (plots::lines("hypervolume", &[("hypervolume".to_string(), hv)], "generation", "hypervolume"))
            }
        }
        section #parallel-section .card data-live-region {
            h2 { "Genes and objectives" }
            p .small {
                "Each line is a feasible candidate across its genes and objectives (each axis its own range); the front in orange."
                @if stride > 1 { " Every " (stride) "th of the others is drawn." }
            }
            (plots::parallel("parallel", &columns, &grey, &coloured))
        }
        section #candidates-section .card data-live-region {
            h2 { "Candidates" }
            form #filter method="get" action=(format!("{base}#candidates-section")) {
                input type="hidden" name="x" value=(view.x);
                input type="hidden" name="y" value=(view.y);
                label { "status " select name="status" {
                    option value="" selected[view.status.is_none()] { "any" }
                    @for st in STATUSES { option value=(st) selected[view.status.as_deref() == Some(st)] { (st) } }
                } }
                label { "generation " input type="number" name="generation" min="0" value=(view.generation.map(|g| g.to_string()).unwrap_or_default()); }
                label { input type="checkbox" name="front" value="1" checked[view.front_only]; " front only" }
                button type="submit" { "Filter" }
            }
            p .small { (rows.len()) " candidates · page " (page) " of " (pages) }
            div .scroll {
                table #candidates {
                    thead { tr {
                        (header("id", "Id")) (header("generation", "Gen")) (header("status", "Status"))
                        @for n in &names { (header(n, &label(n, unit_of(n)))) }
                        (header("rank", "Rank")) th { "Front" } (header("env_steps", "Env steps")) th { "Trained by" }
                    } }
                    tbody {
                        @for c in shown {
                            tr data-candidate=(c.id) .front[front.contains(&c.id)] {
                                td { a href=(format!("/candidates/{}", c.id)) { (c.id) } }
                                td { (c.generation) }
                                td { (status_badge(&c.status)) @if !c.feasible && c.status == "evaluated" { " " span .small { "infeasible" } } }
                                @for n in &names { td .num { (objective(c, n).map_or(String::new(), num)) } }
                                td .num { (c.rank.map_or(String::new(), |r| r.to_string())) }
                                td { @if front.contains(&c.id) { "★" } }
                                td .num { (c.env_steps.map_or(String::new(), |v| v.to_string())) }
                                td .small { (c.completed_by.as_deref().unwrap_or("")) }
                            }
                        }
                    }
                }
            }
            nav .pager {
                @if page > 1 { a #prev-page href=(format!("{base}?{}#candidates-section", view.with(&[("page", (page - 1).to_string())]))) { "← previous" } }
                @if page < pages { a #next-page href=(format!("{base}?{}#candidates-section", view.with(&[("page", (page + 1).to_string())]))) { "next →" } }
            }
        }
    };
    layout(
        Some(ctx),
        &s.name,
        Some((format!("/live?study={}", s.id), stamp)),
        body,
    )
}

// ----- one candidate -----

pub(crate) struct CandidateData {
    pub info: CandidateInfo,
    /// The study's id, name and objectives (with their goals).
    pub study: (i64, String, Vec<flyby_api::ObjectiveInfo>),
    /// Training metric lines (one JSON object per PPO update, each naming its seed).
    pub metrics: Vec<serde_json::Value>,
    /// The job's spec (the vehicle as trained), when it has a job.
    pub spec: Option<flyby_codesign::CandidateSpec>,
    pub summary: Option<serde_json::Value>,
    pub backend: Option<String>,
}

impl CandidateData {
    pub(crate) async fn load(store: &Store, study: i64, id: i64) -> Result<CandidateData, StudyError> {
        let info = flyby_study::report::candidate(store, id).await?;
        let (study_row, file) = flyby_study::load_study(store, study).await?;
        let objectives = flyby_study::report::objectives_of(&file);
        let metrics = store
            .training_metrics(id)
            .await?
            .iter()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        let row = store.candidate(id).await?;
        let spec = match row.job_id {
            Some(j) => serde_json::from_str(&store.job(j).await?.payload_json).ok(),
            None => None,
        };
        let summary = row
            .metrics_summary_json
            .as_deref()
            .and_then(|t| serde_json::from_str(t).ok());
        let backend = match &info.completed_by {
            Some(name) => store
                .workers_overview()
                .await?
                .into_iter()
                .find(|w| &w.worker.info.name == name)
                .and_then(|w| w.worker.info.backend),
            None => None,
        };
        Ok(CandidateData {
            info,
            study: (study_row.id, study_row.name, objectives),
            metrics,
            spec,
            summary,
            backend,
        })
    }
}

/// Labels and units of the vehicle summary's keys, in the order shown.
const VEHICLE: [(&str, &str, &str); 12] = [
    ("mass_kg", "mass", "kg"),
    ("thrust_to_weight", "thrust / weight", ""),
    ("loaded_max_speed_rad_s", "loaded top rotor speed", "rad/s"),
    ("hover_power_w", "hover power (shaft)", "W"),
    ("hover_electrical_power_w", "hover power (electrical)", "W"),
    ("hover_endurance_min", "hover endurance", "min"),
    ("tip_mach", "tip Mach at top speed", ""),
    ("full_throttle_current_a", "full-throttle current", "A"),
    ("span_m", "span over the disks", "m"),
    ("arm_length_m", "arm length", "m"),
    ("rotor_radius_m", "rotor radius", "m"),
    ("blades", "blades", ""),
];

fn value_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Number(n) => n.as_f64().map_or(n.to_string(), num),
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Null => "—".into(),
        other => other.to_string(),
    }
}

/// `{mean, stderr}` or a plain number, as `m ± s`.
fn stat_text(v: &serde_json::Value) -> String {
    match (
        v.get("mean").and_then(|m| m.as_f64()),
        v.get("stderr").and_then(|m| m.as_f64()),
    ) {
        (Some(m), Some(s)) => format!("{} ± {}", num(m), num(s)),
        (Some(m), None) => num(m),
        _ => value_text(v),
    }
}

/// `(seed, [(steps, value)])` series of metric `key` from the training lines.
fn curves(metrics: &[serde_json::Value], key: &str) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut by_seed: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for m in metrics {
        let seed = m.get("seed").map_or("seed".to_string(), |s| format!("seed {s}"));
        if let (Some(x), Some(y)) = (
            m.get("steps").and_then(|v| v.as_f64()),
            m.get(key).and_then(|v| v.as_f64()),
        ) {
            by_seed.entry(seed).or_default().push((x, y));
        }
    }
    by_seed.into_iter().collect()
}

pub(crate) fn candidate(ctx: &Ctx, d: &CandidateData, stamp: &str) -> Markup {
    let c = &d.info;
    let (study_id, study_name, objectives) = &d.study;
    let vehicle = c.vehicle.as_object();
    let returns = curves(&d.metrics, "mean_return");
    let success = curves(&d.metrics, "success_rate");
    let seeds: Vec<&serde_json::Value> = d
        .summary
        .as_ref()
        .and_then(|v| v.get("seeds"))
        .and_then(|v| v.as_array())
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let flight_keys: Vec<String> = seeds
        .iter()
        .filter_map(|sd| sd.pointer("/eval/flight").and_then(|f| f.as_object()))
        .flat_map(|f| f.iter().filter(|(_, v)| !v.is_null()).map(|(k, _)| k.clone()))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let body = html! {
        p .crumbs { a href="/" { "Studies" } " / " a href=(format!("/studies/{study_id}")) { (study_name) } " / candidate " (c.id) }
        h1 { "Candidate " (c.id) }
        section #candidate-summary data-live-region {
            div .facts {
                span { "generation " (c.generation) }
                span { "status " (status_badge(&c.status)) }
                span { @if c.feasible { span .badge.completed { "feasible" } } @else { span .badge.failed { "not feasible" } } }
                @if let Some(r) = c.rank { span { "rank " (r) } }
                @if let Some(x) = c.crowding { span { "crowding " @if x > 1e300 { "∞ (a boundary point)" } @else { (num(x)) } } }
                @if let Some(sr) = c.success_rate { span { "success rate " (num(sr)) } }
            }
            @if let Some(r) = &c.failure_reason { p .error { (r) } }
            @if let Some(e) = &c.last_error { p .small { "last error reported: " (e) } }
            div .grid {
                div .card {
                    h2 { "Objectives" }
                    div .scroll { table #objectives {
                        thead { tr { th { "objective" } th { "value" } th { "± stderr" } th { "goal" } } }
                        tbody {
                            @for o in objectives {
                                @let v = c.objectives.as_ref().and_then(|m| m.get(&o.name)).copied();
                                tr {
                                    th { (label(&o.name, unit_of(&o.name))) }
                                    @if let Some(v) = v {
                                        td .num data-objective=(o.name) data-value=(v.to_string()) { (num(v)) }
                                    } @else {
                                        td .num { "—" }
                                    }
                                    td .num { (c.objective_stderr.as_ref().and_then(|m| m.get(&o.name)).map_or(String::new(), |e| num(*e))) }
                                    td { (o.direction) }
                                }
                            }
                        }
                    } }
                }
                div .card {
                    h2 { "Genome" }
                    table #genome { tbody {
                        @if let Some(g) = c.genome.as_object() {
                            @for (k, v) in g { tr { th { (k) } td .num { (value_text(v)) } } }
                        }
                    } }
                }
                div .card {
                    h2 { "Vehicle" }
                    table #vehicle { tbody {
                        @if let Some(v) = vehicle {
                            @for (key, name, unit) in VEHICLE {
                                @if let Some(x) = v.get(key) {
                                    tr { th { (label(name, unit)) } td .num data-key=(key) { (value_text(x)) } }
                                    @if key == "loaded_max_speed_rad_s" {
                                        @if let Some(w) = x.as_f64() { tr { th { "loaded top rotor speed [rpm]" } td .num { (num(w * 60.0 / std::f64::consts::TAU)) } } }
                                    }
                                }
                            }
                            @for (k, x) in v.iter().filter(|(k, _)| !VEHICLE.iter().any(|(n, _, _)| n == k)) {
                                tr { th { (k) } td .num data-key=(k) { (value_text(x)) } }
                            }
                        } @else {
                            tr { td { "No vehicle could be built from this genome." } }
                        }
                    } }
                }
                div .card {
                    h2 { "Margins" }
                    p .small { "required / available − 1: at most 0 is within the limit." }
                    table #margins { tbody {
                        @if let Some(m) = c.margins.as_object() {
                            @for (k, v) in m {
                                @let ok = v.as_f64().is_some_and(|x| x <= 0.0);
                                tr { th { (k) } td .num { (value_text(v)) } td { @if ok { span .badge.completed { "ok" } } @else { span .badge.failed { "over" } } } }
                            }
                        }
                    } }
                }
                div .card {
                    h2 { "Airframe (top view, to scale)" }
                    @if let Some(spec) = &d.spec {
                        @let v = &spec.vehicle;
                        @let rotors = v.layout.rotor_xy(v.arm_length_m);
                        @let radius = v.rotor.radius_m.or_else(|| c.vehicle.get("rotor_radius_m").and_then(|r| r.as_f64())).unwrap_or(0.0);
                        (plots::airframe(&rotors, radius, (v.mass.body_size_m[0], v.mass.body_size_m[1])))
                    } @else {
                        p .empty { "Not trained, so no vehicle spec was stored." }
                    }
                }
                div .card #trained-by {
                    h2 { "Training" }
                    table { tbody {
                        tr { th { "trained by" } td { (c.completed_by.as_deref().unwrap_or("—")) } }
                        tr { th { "worker version" } td { (c.worker_version.as_deref().unwrap_or("—")) } }
                        tr { th { "backend" } td { (d.backend.as_deref().unwrap_or(if c.completed_by.as_deref() == Some("local") { "local runner" } else { "—" })) } }
                        tr { th { "job" } td { (c.job_state.as_deref().unwrap_or("—")) @if let (Some(a), Some(m)) = (c.attempt, c.max_attempts) { " · attempt " (a) " of " (m) } } }
                        tr { th { "environment steps" } td { (c.env_steps.map_or("—".to_string(), |v| v.to_string())) } }
                        @if let Some(r) = c.rung {
                            tr #race { th { "race" } td {
                                "rung " (r + 1)
                                @if let Some(f) = c.fidelity { " · result at " (format!("{:.0}", f * 100.0)) " % of the budget" @if f < 1.0 { " (raced out)" } }
                            } }
                        }
                        tr { th { "warm start" } td {
                            @if let Some(i) = &c.inherited_from {
                                "from " a href=(format!("/candidates/{}", i.candidate)) { "candidate " (i.candidate) }
                                " " span .small.mono { (i.policy_sha256.get(..12).unwrap_or("")) "…" }
                            } @else { "from scratch" }
                        } }
                    } }
                    @if c.policy_id.is_some() {
                        p { a #policy .button href=(format!("/candidates/{}/policy", c.id)) { "Download the policy (safetensors)" } }
                    }
                }
            }
            @if !returns.is_empty() {
                div .grid {
                    div .card { h2 { "Training curve: mean return" } (plots::lines("training", &returns, "environment steps", "mean episode return")) }
                    div .card { h2 { "Training curve: success rate" } (plots::lines("training-success", &success, "environment steps", "success rate")) }
                }
            }
            @if !seeds.is_empty() {
                section .card {
                    h2 { "Evaluation on held-out episodes" }
                    div .scroll {
                        table #evaluation {
                            thead { tr {
                                th { "seed" } th { "steps" } th { "stop" } th { "episodes" } th { "success rate" } th { "mean return" }
                                @for k in &flight_keys { th { (k) } }
                            } }
                            tbody {
                                @for sd in &seeds {
                                    tr {
                                        td .mono { (sd.get("seed").map_or(String::new(), |v| v.to_string())) }
                                        td .num { (sd.get("steps").map_or(String::new(), value_text)) }
                                        td { (sd.get("stop").and_then(|v| v.as_str()).unwrap_or("")) }
                                        td .num { (sd.pointer("/eval/episodes").map_or(String::new(), value_text)) }
                                        td .num {
                                            (sd.pointer("/eval/success_rate").map_or(String::new(), value_text))
                                            @if let Some(e) = sd.pointer("/eval/success_rate_stderr").and_then(|v| v.as_f64()) { " ± " (num(e)) }
                                        }
                                        td .num {
                                            (sd.pointer("/eval/mean_return").map_or(String::new(), value_text))
                                            @if let Some(e) = sd.pointer("/eval/mean_return_stderr").and_then(|v| v.as_f64()) { " ± " (num(e)) }
                                        }
                                        @for k in &flight_keys {
                                            td .num { (sd.pointer(&format!("/eval/flight/{k}")).map_or(String::new(), stat_text)) }
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    };
    layout(
        Some(ctx),
        &format!("Candidate {}", c.id),
        Some((format!("/live?study={study_id}"), stamp)),
        body,
    )
}

// ----- workers -----

pub(crate) fn workers(
    ctx: &Ctx,
    list: &[WorkerOverview],
    seen: &HashMap<i64, i64>,
    alive_within_ms: i64,
    now: i64,
    stamp: &str,
) -> Markup {
    let body = html! {
        h1 { "Workers" }
        section #workers-section data-live-region {
            @if list.is_empty() {
                p .empty { "No worker has registered." }
            } @else {
                div .scroll {
                    table #workers {
                        thead { tr {
                            th { "Name" } th { "State" } th { "Backend" } th { "Device" } th { "Version" }
                            th { "Leases now" } th { "Results" } th { "Last seen" } th { "Registered" }
                        } }
                        tbody {
                            @for w in list {
                                @let last = seen.get(&w.worker.id).copied().unwrap_or(0).max(w.worker.last_seen);
                                @let alive = now - last <= alive_within_ms;
                                @let i = &w.worker.info;
                                tr data-worker=(i.name) {
                                    td { (i.name) }
                                    td .alive { @if alive { span .badge.running { "alive" } } @else { span .badge.cancelled { "gone" } } }
                                    td { (i.backend.as_deref().unwrap_or("—")) }
                                    td { (i.gpu.as_deref().unwrap_or("CPU")) @if let Some(c) = i.cores { " · " (c) " cores" } }
                                    td { (i.version.as_deref().unwrap_or("—")) }
                                    td {
                                        @if w.leases.is_empty() { "—" }
                                        @for l in &w.leases {
                                            a href=(format!("/candidates/{}", l.candidate)) { "candidate " (l.candidate) }
                                            " (study " (l.study) ", expires in " (span(l.expires_at - now)) ") "
                                        }
                                    }
                                    td .num { (w.jobs_done) }
                                    td .small { (time(last)) " (" (span(now - last)) " ago)" }
                                    td .small { (time(w.worker.registered_at)) }
                                }
                            }
                        }
                    }
                }
            }
        }
    };
    layout(Some(ctx), "Workers", Some(("/live".into(), stamp)), body)
}
