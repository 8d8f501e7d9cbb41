//! `study submit` and `study cancel`.

use anyhow::Context;

use super::{CancelArgs, SubmitArgs, open_existing};
use crate::cmd::remote::Source;

pub(super) async fn submit(a: SubmitArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    // A fast, clear error for a bad file before anything is sent (the server checks again).
    flyby_codesign::Study::from_toml_str(&text, &a.file.display().to_string())?;
    let r = crate::cmd::remote::Remote::new(&a.server, &a.credentials)?;
    let resp = r
        .call_once(&format!("submitting {}", a.file.display()), || {
            r.client.submit_study_toml(&text)
        })
        .await?;
    if a.json {
        println!("{}", serde_json::json!({ "id": resp.id }));
    } else {
        eprintln!(
            "study {} `{}` submitted ({}); follow it with `flyby study watch {} --server {}`",
            resp.id, resp.name, resp.status, resp.id, a.server
        );
        println!("{}", resp.id);
    }
    Ok(())
}

pub(super) async fn cancel(a: CancelArgs) -> anyhow::Result<()> {
    let resp = match a.source.source()? {
        Source::Local(db) => {
            let store = open_existing(&db).await?;
            store.cancel_study(a.id, flyby_study::now_ms()).await?;
            flyby_api::CancelResponse {
                id: a.id,
                status: store.study(a.id).await?.status.to_string(),
            }
        }
        Source::Remote(r) => {
            r.call(&format!("cancelling study {}", a.id), || {
                r.client.cancel_study(a.id)
            })
            .await?
        }
    };
    if a.json {
        println!("{}", serde_json::to_string(&resp)?);
    } else {
        println!("study {}: {}", resp.id, resp.status);
    }
    Ok(())
}
