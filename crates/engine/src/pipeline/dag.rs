//! The stage graph (petgraph): edges, cycle detection that prints the cycle, renderings.

use super::error::PipelineError;
use super::{Dep, Foreach, Pipeline};
use petgraph::algo::{tarjan_scc, toposort};
use petgraph::graph::{DiGraph, NodeIndex};
use petgraph::visit::EdgeRef;

/// Why one stage depends on another.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeKind {
    /// `deps: [stage]`: all of its outputs.
    Dep,
    /// `foreach: stage`: one job per produced file.
    Foreach,
    /// A path dep that a job of the other stage produces.
    File,
}

pub struct StageGraph {
    pub graph: DiGraph<usize, EdgeKind>,
    /// Stage indices in an order where every upstream comes first.
    pub order: Vec<usize>,
}

impl StageGraph {
    /// Builds the graph from declared edges plus `extra` (upstream, downstream) file edges
    /// found while planning; a cycle is an error that prints it.
    pub fn new(p: &Pipeline, extra: &[(usize, usize)]) -> Result<StageGraph, PipelineError> {
        let mut graph = DiGraph::new();
        let nodes: Vec<NodeIndex> = p.stages.iter().map(|s| graph.add_node(s.index)).collect();
        let idx = |name: &str| p.stage(name).map(|s| s.index).expect("validated stage name");
        for s in &p.stages {
            for d in &s.deps {
                if let Dep::Stage(up) = d {
                    graph.update_edge(nodes[idx(up)], nodes[s.index], EdgeKind::Dep);
                }
            }
            if let Some(Foreach::Stage { stage, .. }) = &s.foreach {
                graph.update_edge(nodes[idx(stage)], nodes[s.index], EdgeKind::Foreach);
            }
        }
        for &(up, down) in extra {
            if graph.find_edge(nodes[up], nodes[down]).is_none() {
                graph.add_edge(nodes[up], nodes[down], EdgeKind::File);
            }
        }
        if toposort(&graph, None).is_err() {
            return Err(cycle_error(p, &graph));
        }
        // Kahn's algorithm taking the earliest-written ready stage first: a stable order
        // that follows the file where the graph allows.
        let mut indegree: Vec<usize> =
            nodes.iter().map(|&n| graph.neighbors_directed(n, petgraph::Direction::Incoming).count()).collect();
        let mut ready: std::collections::BTreeSet<usize> = (0..nodes.len()).filter(|&i| indegree[i] == 0).collect();
        let mut order = Vec::with_capacity(nodes.len());
        while let Some(i) = ready.pop_first() {
            order.push(i);
            for m in graph.neighbors(nodes[i]) {
                let k = graph[m];
                indegree[k] -= 1;
                if indegree[k] == 0 {
                    ready.insert(k);
                }
            }
        }
        Ok(StageGraph { order, graph })
    }

    pub fn upstream(&self, stage: usize) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .graph
            .edges_directed(NodeIndex::new(stage), petgraph::Direction::Incoming)
            .map(|e| self.graph[e.source()])
            .collect();
        v.sort();
        v
    }

    pub fn render(&self, p: &Pipeline, format: DagFormat) -> String {
        let name = |i: usize| p.stages[i].name.as_str();
        let label = |i: usize| {
            let s = &p.stages[i];
            let kind = match &s.action {
                super::Action::Shell(_) => "run".to_string(),
                super::Action::Builtin { kind, .. } => format!("uses {kind}"),
            };
            match &s.foreach {
                Some(Foreach::Input(n)) => format!("{} ({kind}, foreach {n})", s.name),
                Some(Foreach::Stage { stage, .. }) => format!("{} ({kind}, foreach {stage})", s.name),
                None => format!("{} ({kind})", s.name),
            }
        };
        let mut edges: Vec<(usize, usize, EdgeKind)> = self
            .graph
            .edge_references()
            .map(|e| (self.graph[e.source()], self.graph[e.target()], *e.weight()))
            .collect();
        edges.sort_by_key(|e| (e.0, e.1));
        let mut out = String::new();
        match format {
            DagFormat::Dot => {
                out.push_str(&format!("digraph \"{}\" {{\n  rankdir=LR;\n  node [shape=box];\n", p.name));
                for &i in &self.order {
                    out.push_str(&format!("  \"{}\" [label=\"{}\"];\n", name(i), label(i)));
                }
                for (a, b, k) in edges {
                    let style = match k {
                        EdgeKind::Dep => "",
                        EdgeKind::Foreach => " [style=bold, label=\"foreach\"]",
                        EdgeKind::File => " [style=dashed]",
                    };
                    out.push_str(&format!("  \"{}\" -> \"{}\"{style};\n", name(a), name(b)));
                }
                out.push_str("}\n");
            }
            DagFormat::Mermaid => {
                out.push_str("flowchart LR\n");
                for &i in &self.order {
                    out.push_str(&format!("  {}[\"{}\"]\n", name(i), label(i)));
                }
                for (a, b, k) in edges {
                    let arrow = match k {
                        EdgeKind::Dep => "-->",
                        EdgeKind::Foreach => "==>|foreach|",
                        EdgeKind::File => "-.->",
                    };
                    out.push_str(&format!("  {} {arrow} {}\n", name(a), name(b)));
                }
            }
            DagFormat::Text => {
                for &i in &self.order {
                    let ups: Vec<&str> = self.upstream(i).into_iter().map(name).collect();
                    if ups.is_empty() {
                        out.push_str(&format!("{}\n", label(i)));
                    } else {
                        out.push_str(&format!("{}  <- {}\n", label(i), ups.join(", ")));
                    }
                }
            }
        }
        out
    }
}

/// How [`StageGraph::render`] draws the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DagFormat {
    /// Graphviz.
    Dot,
    /// A Mermaid flowchart.
    Mermaid,
    /// One line per stage with its upstream stages.
    Text,
}

impl DagFormat {
    /// Every format, in the order `--help` lists them.
    pub const ALL: [DagFormat; 3] = [DagFormat::Dot, DagFormat::Mermaid, DagFormat::Text];

    /// Its name on the command line and in `hangar dag --json`.
    pub fn name(self) -> &'static str {
        match self {
            DagFormat::Dot => "dot",
            DagFormat::Mermaid => "mermaid",
            DagFormat::Text => "text",
        }
    }
}

impl std::fmt::Display for DagFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no [`DagFormat`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown graph format `{0}`")]
pub struct UnknownDagFormat(pub String);

impl hangar_util::hint::Hint for UnknownDagFormat {
    fn hint(&self) -> Option<String> {
        Some("one of dot, mermaid, text".into())
    }
}

impl std::str::FromStr for DagFormat {
    type Err = UnknownDagFormat;

    fn from_str(s: &str) -> Result<DagFormat, UnknownDagFormat> {
        DagFormat::ALL.into_iter().find(|f| f.name() == s).ok_or_else(|| UnknownDagFormat(s.to_string()))
    }
}

fn cycle_error(p: &Pipeline, graph: &DiGraph<usize, EdgeKind>) -> PipelineError {
    // The smallest strongly connected component with an edge inside holds a cycle; walk it.
    let scc = tarjan_scc(graph)
        .into_iter()
        .filter(|c| c.len() > 1 || graph.find_edge(c[0], c[0]).is_some())
        .min_by_key(|c| graph[*c.iter().min_by_key(|n| graph[**n]).unwrap()])
        .unwrap_or_default();
    let start = *scc.iter().min_by_key(|n| graph[**n]).expect("a cycle exists");
    // Breadth-first search inside the component from `start` back to `start`.
    let mut prev = std::collections::HashMap::new();
    let mut queue = std::collections::VecDeque::from([start]);
    let mut end = None;
    'bfs: while let Some(n) = queue.pop_front() {
        let mut next: Vec<NodeIndex> = graph.neighbors(n).filter(|m| scc.contains(m)).collect();
        next.sort_by_key(|m| graph[*m]);
        for m in next {
            if m == start {
                end = Some(n);
                break 'bfs;
            }
            if let std::collections::hash_map::Entry::Vacant(e) = prev.entry(m) {
                e.insert(n);
                queue.push_back(m);
            }
        }
    }
    let mut path = vec![start];
    let mut cur = end.unwrap_or(start);
    while cur != start {
        path.push(cur);
        cur = prev[&cur];
    }
    path[1..].reverse();
    path.push(start);
    let names: Vec<&str> = path.iter().map(|n| p.stages[graph[*n]].name.as_str()).collect();
    let first = &p.stages[graph[start]].name;
    p.error(format!("stages.{first}"), format!("the stages form a cycle: {}", names.join(" -> ")))
}

#[cfg(test)]
mod tests {
    use super::DagFormat;

    #[test]
    fn formats_parse_by_their_names_only() {
        for f in DagFormat::ALL {
            assert_eq!(f.name().parse::<DagFormat>(), Ok(f));
            assert_eq!(f.to_string(), f.name());
        }
        let e = "Dot".parse::<DagFormat>().unwrap_err();
        assert_eq!(e.to_string(), "unknown graph format `Dot`");
        assert_eq!(hangar_util::hint::Hint::hint(&e).as_deref(), Some("one of dot, mermaid, text"));
    }
}
