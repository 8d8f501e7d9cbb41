//! Where a study command reads: a local database or a server, one interface.

use std::collections::BTreeMap;

use flyby_store::Store;
use flyby_study::report;

use super::open_reading;
use crate::cmd::remote::{Source, SourceArgs, WATCH_RETRY_BUDGET};

/// A study's reports, from a local database or a server.
pub(super) enum Reader {
    Local(Store),
    Remote(crate::cmd::remote::Remote),
}

impl Reader {
    pub(super) async fn new(source: &SourceArgs) -> anyhow::Result<Reader> {
        Ok(match source.source()? {
            Source::Local(db) => Reader::Local(open_reading(&db).await?),
            Source::Remote(r) => Reader::Remote(r),
        })
    }

    /// Closes a local database before the command exits: the pool's connections end
    /// cleanly, so SQLite removes the `-wal` and `-shm` files they opened (a runtime shut
    /// down under open connections leaves them behind).
    pub(super) async fn close(&self) {
        if let Reader::Local(store) = self {
            store.close().await;
        }
    }

    pub(super) async fn show(&self, id: i64) -> anyhow::Result<flyby_api::StudyShow> {
        Ok(match self {
            Reader::Local(store) => report::show(store, id).await?,
            Reader::Remote(r) => r.call(&format!("study {id}"), || r.client.study(id)).await?,
        })
    }

    pub(super) async fn candidates(
        &self,
        id: i64,
        generation: Option<u32>,
    ) -> anyhow::Result<flyby_api::CandidateList> {
        Ok(match self {
            Reader::Local(store) => report::candidates(store, id, generation).await?,
            Reader::Remote(r) => {
                r.call(&format!("study {id}'s candidates"), || {
                    r.client.candidates(id, generation)
                })
                .await?
            }
        })
    }

    /// One look for `study watch`: a server that restarts is waited for.
    pub(super) async fn poll(&self, id: i64) -> anyhow::Result<flyby_api::StudyShow> {
        match self {
            Reader::Local(_) => self.show(id).await,
            Reader::Remote(r) => {
                r.call_with(
                    &format!("study {id}"),
                    WATCH_RETRY_BUDGET,
                    flyby_client::ClientError::is_transient,
                    || r.client.study(id),
                )
                .await
            }
        }
    }

    pub(super) async fn export_text(&self, id: i64, format: &str) -> anyhow::Result<String> {
        match self {
            Reader::Local(store) => export_text(store, id, format).await,
            Reader::Remote(r) => {
                let f = if format == "csv" {
                    flyby_client::ParetoFormat::Csv
                } else {
                    flyby_client::ParetoFormat::Json
                };
                r.call(&format!("the Pareto front of study {id}"), || {
                    r.client.pareto_text(id, f)
                })
                .await
            }
        }
    }

    /// What the plot shows: the front, every feasible evaluated candidate's objectives (within
    /// the margins, flying the mission), and the hypervolume by generation.
    pub(super) async fn plot_data(&self, id: i64) -> anyhow::Result<PlotData> {
        Ok(match self {
            Reader::Local(store) => {
                let pareto = report::pareto(store, id).await?;
                let evaluated = report::candidates(store, id, None)
                    .await?
                    .candidates
                    .into_iter()
                    .filter(|c| c.feasible)
                    .filter_map(|c| c.objectives)
                    .collect();
                let hypervolume = report::hypervolume_by_generation(store, id).await?;
                PlotData {
                    pareto,
                    evaluated,
                    hypervolume,
                    baseline: None,
                }
            }
            Reader::Remote(r) => {
                let what = format!("study {id}");
                let pareto = r.call(&what, || r.client.pareto(id)).await?;
                let evaluated = r
                    .call(&what, || r.client.candidates(id, None))
                    .await?
                    .candidates
                    .into_iter()
                    .filter(|c| c.feasible)
                    .filter_map(|c| c.objectives)
                    .collect();
                let hypervolume = r
                    .call(&what, || r.client.generations(id))
                    .await?
                    .generations
                    .into_iter()
                    .filter_map(|g| g.hypervolume.map(|h| (g.generation, h)))
                    .collect();
                PlotData {
                    pareto,
                    evaluated,
                    hypervolume,
                    baseline: None,
                }
            }
        })
    }
}

pub(super) async fn export_text(store: &Store, id: i64, format: &str) -> anyhow::Result<String> {
    let p = report::pareto(store, id).await?;
    Ok(match format {
        "csv" => p.to_csv(),
        _ => p.to_json_text(),
    })
}

/// What `pareto plot` draws.
pub(super) struct PlotData {
    pub(super) pareto: flyby_api::ParetoExport,
    /// Objectives of every feasible evaluated candidate (the grey points).
    pub(super) evaluated: Vec<BTreeMap<String, f64>>,
    /// (generation, hypervolume) of the generations that have one.
    pub(super) hypervolume: Vec<(u32, f64)>,
    /// A compared baseline's name and objectives, marked on the front panels.
    pub(super) baseline: Option<(String, BTreeMap<String, f64>)>,
}
