//! Selection: which rule set of a [`RuleDb`] applies to a [`Query`]. Among the sets of
//! the asked solver and model whose range holds the condition, the one nearest its range
//! centre wins; no solver/model match or no covering range is a [`RulesError::NoRuleSet`]
//! naming what is known or the nearest sets.

use super::types::{ConditionRange, Range, RuleDb, RuleSet};
use crate::rules::flow::{Derived, FlowCondition};
use crate::rules::RulesError;

/// A flow condition and, optionally, the solver and model it is for.
#[derive(Debug, Clone, PartialEq)]
pub struct Query {
    pub solver: Option<String>,
    pub model: Option<String>,
    pub flow: FlowCondition,
}

/// The rule set chosen for a query.
#[derive(Debug, Clone)]
pub struct Selection<'a> {
    pub set: &'a RuleSet,
    /// Other sets whose range also holds the condition (the chosen one is nearest its centre).
    pub also_matching: Vec<&'a RuleSet>,
}

impl RuleDb {
    /// The rule set for a query: among the sets of the solver and model (when given) whose
    /// range holds the condition, the one whose range centre is nearest. Outside every
    /// range it is an error naming the nearest sets.
    pub fn select(&self, q: &Query) -> Result<Selection<'_>, RulesError> {
        let derived = q.flow.derive()?;
        let mut candidates: Vec<&RuleSet> = self.sets.iter().collect();
        for (what, wanted, get) in [
            ("solver", &q.solver, (|s: &RuleSet| s.solver.clone()) as fn(&RuleSet) -> String),
            ("model", &q.model, |s: &RuleSet| s.model.clone()),
        ] {
            let Some(w) = wanted else { continue };
            let kept: Vec<&RuleSet> = candidates.iter().copied().filter(|s| get(s).eq_ignore_ascii_case(w)).collect();
            if kept.is_empty() {
                let mut have: Vec<String> = candidates.iter().map(|s| get(s)).collect();
                have.sort();
                have.dedup();
                let hint = hangar_util::suggest::did_you_mean(&w.to_lowercase(), have.iter().map(String::as_str))
                    .map(|h| format!(" (did you mean `{h}`?)"))
                    .unwrap_or_default();
                let scope = if what == "model" {
                    q.solver.as_deref().map(|s| format!(" for solver `{s}`")).unwrap_or_default()
                } else {
                    String::new()
                };
                return Err(RulesError::NoRuleSet {
                    message: format!("no rule set has {what} `{w}`{hint}{scope}; known: {}", have.join(", ")),
                    nearest: vec![],
                });
            }
            candidates = kept;
        }
        let spans = Spans::of(&candidates);
        let mut inside: Vec<(&RuleSet, f64)> = candidates
            .iter()
            .filter(|s| s.condition.contains(&q.flow, &derived))
            .map(|s| (*s, spans.centre_distance(&s.condition, &q.flow, &derived)))
            .collect();
        if inside.is_empty() {
            let mut near: Vec<(&RuleSet, f64)> =
                candidates.iter().map(|s| (*s, spans.gap_distance(&s.condition, &q.flow, &derived))).collect();
            near.sort_by(|a, b| a.1.total_cmp(&b.1));
            let nearest: Vec<String> = near.iter().take(3).map(|(s, _)| s.name.clone()).collect();
            let listed: Vec<String> =
                near.iter().take(3).map(|(s, d)| format!("`{}` ({}; distance {d:.2})", s.name, s.condition)).collect();
            let mut what =
                format!("Mach {}, altitude {} m, Re {:.3e}", q.flow.mach, q.flow.altitude_m, derived.reynolds);
            for (k, v) in [("solver", &q.solver), ("model", &q.model)] {
                if let Some(v) = v {
                    what.push_str(&format!(", {k} `{v}`"));
                }
            }
            return Err(RulesError::NoRuleSet {
                message: format!("no rule set covers {what}; nearest: {}", listed.join(", ")),
                nearest,
            });
        }
        inside.sort_by(|a, b| a.1.total_cmp(&b.1));
        let set = inside[0].0;
        Ok(Selection { set, also_matching: inside[1..].iter().map(|(s, _)| *s).collect() })
    }
}

/// Normalisation for distances in condition space: each axis divided by the span of the
/// candidates' ranges on it (Reynolds number on a log scale, as it spans decades).
struct Spans {
    mach: f64,
    altitude: f64,
    log_re: f64,
}

impl Spans {
    fn of(sets: &[&RuleSet]) -> Spans {
        let span = |f: &dyn Fn(&RuleSet) -> Option<Range>| {
            let rs: Vec<Range> = sets.iter().filter_map(|s| f(s)).collect();
            let lo = rs.iter().map(|r| r.lo).fold(f64::INFINITY, f64::min);
            let hi = rs.iter().map(|r| r.hi).fold(f64::NEG_INFINITY, f64::max);
            if hi > lo {
                hi - lo
            } else {
                1.0
            }
        };
        Spans {
            mach: span(&|s| Some(s.condition.mach)),
            altitude: span(&|s| Some(s.condition.altitude_m)),
            log_re: span(&|s| s.condition.reynolds.map(|r| Range { lo: r.lo.log10(), hi: r.hi.log10() })),
        }
    }

    /// How far the condition lies outside a range (0 inside).
    fn gap_distance(&self, c: &ConditionRange, flow: &FlowCondition, d: &Derived) -> f64 {
        let mut sq =
            (c.mach.gap(flow.mach) / self.mach).powi(2) + (c.altitude_m.gap(flow.altitude_m) / self.altitude).powi(2);
        if let Some(r) = c.reynolds {
            sq += (Range { lo: r.lo.log10(), hi: r.hi.log10() }.gap(d.reynolds.log10()) / self.log_re).powi(2);
        }
        sq.sqrt()
    }

    /// How far the condition lies from a range's centre.
    fn centre_distance(&self, c: &ConditionRange, flow: &FlowCondition, d: &Derived) -> f64 {
        let mid = |r: Range| 0.5 * (r.lo + r.hi);
        let mut sq = ((flow.mach - mid(c.mach)) / self.mach).powi(2)
            + ((flow.altitude_m - mid(c.altitude_m)) / self.altitude).powi(2);
        if let Some(r) = c.reynolds {
            sq += ((d.reynolds.log10() - 0.5 * (r.lo.log10() + r.hi.log10())) / self.log_re).powi(2);
        }
        sq.sqrt()
    }
}
