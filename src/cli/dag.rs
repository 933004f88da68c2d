//! `hangar dag`: the planned stage graph (declared edges plus those that path deps on
//! produced files add) as text, Graphviz or Mermaid.

use super::context::Env;
use super::error::CliError;
use crate::ops::plan;
use hangar_engine::pipeline::dag::DagFormat;
use std::path::Path;

pub fn dag(env: &Env, path: &Path, format: DagFormat) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let (graph, warnings) = plan::planned_graph(env, &p)?;
    for w in &warnings {
        hangar_util::errln!("warning: {w}");
    }
    let text = graph.render(&p, format);
    if env.json {
        outln!("{}", serde_json::json!({ "format": format.name(), "graph": text }));
    } else {
        out!("{text}");
    }
    Ok(0)
}
