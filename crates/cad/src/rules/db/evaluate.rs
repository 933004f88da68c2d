//! Evaluation: a [`RuleSet`] at one flow condition to concrete [`MeshSettings`], with the
//! checks only a condition allows (positive sizes, growth rates at least 1, edge lengths
//! that follow the refinement order), and the order a part's settings are evaluated in
//! (each after the settings it uses), which loading computes once.

use super::types::{Key, MeshSettings, PartSettings, RuleSet, RuleSetInfo, Setting};
use crate::rules::flow::{self, FlowCondition};
use crate::rules::RulesError;
use indexmap::IndexMap;

impl RuleSet {
    pub fn info(&self) -> RuleSetInfo {
        RuleSetInfo {
            name: self.name.clone(),
            file: self.file.clone(),
            solver: self.solver.clone(),
            model: self.model.clone(),
            simulation: self.simulation.clone(),
            condition: self.condition.clone(),
        }
    }

    /// The settings at `flow`. The condition need not lie in the set's range (selection
    /// checks that); settings must come out positive, growth rates at least 1, and edge
    /// lengths must not grow towards the finer end of the refinement order.
    pub fn evaluate(&self, flow: &FlowCondition) -> Result<MeshSettings, RulesError> {
        let derived = flow.derive()?;
        let at = format!(
            "at Mach {}, altitude {} m, length {} m, y+ {}",
            flow.mach, flow.altitude_m, flow.length_m, flow.yplus
        );
        let mut scope = flow::variables(flow, &derived);
        let mut vars = IndexMap::new();
        for (name, s) in &self.vars {
            let v = self.eval(s, &scope, &format!("vars.{name}"))?;
            scope.insert(name.clone(), v);
            vars.insert(name.clone(), v);
        }
        let mut parts = IndexMap::new();
        for (part, rule) in &self.parts {
            let mut local = scope.clone();
            let mut values = [0.0; 4];
            for &i in &rule.eval_order {
                let key = Key::ALL[i];
                let s = &rule.settings[i];
                let path = format!("parts.{part}.{}", key.name());
                let v = self.eval(s, &local, &path)?;
                let (ok, need) = match key {
                    Key::GrowthRate => (v >= 1.0, "at least 1"),
                    _ => (v > 0.0, "positive"),
                };
                if !ok {
                    return Err(RulesError::Invalid {
                        file: self.file.clone(),
                        line: s.line,
                        column: None,
                        message: format!("`{path}` = `{}` gives {v} {at}; it must be {need}", s.text),
                    });
                }
                local.insert(key.name().to_string(), v);
                values[i] = v;
            }
            parts.insert(
                *part,
                PartSettings {
                    edge_length: values[0],
                    surface_cells: rule.surface_cells,
                    volume_cells: rule.volume_cells,
                    initial_wall_spacing: values[1],
                    growth_rate: values[2],
                    collision_buffer: values[3],
                },
            );
        }
        for w in self.refinement_order.windows(2) {
            let (fine, coarse) = (parts[&w[0]].edge_length, parts[&w[1]].edge_length);
            if fine > coarse {
                return Err(RulesError::Invalid {
                    file: self.file.clone(),
                    line: self.order_line,
                    column: None,
                    message: format!(
                        "`refinement_order` ranks `{}` finer than `{}`, but {at} its edge_length {fine} m exceeds {coarse} m",
                        w[0], w[1]
                    ),
                });
            }
        }
        Ok(MeshSettings {
            rule_set: self.info(),
            flow: *flow,
            derived,
            vars,
            refinement_order: self.refinement_order.clone(),
            parts,
        })
    }

    fn eval(&self, s: &Setting, scope: &IndexMap<String, f64>, key: &str) -> Result<f64, RulesError> {
        s.expr.eval(scope).map_err(|error| RulesError::Expr {
            file: Some(self.file.clone()),
            line: s.line,
            column: s.column.map(|c| c + error.column - 1),
            key: key.to_string(),
            text: s.text.clone(),
            error: Box::new(error),
        })
    }

    /// Evaluates the set at the centre and the corners of its Mach-altitude range, for a
    /// 30 m aircraft at y+ 1, so that `check` catches what only evaluation can (division
    /// by zero, non-positive sizes, an inconsistent refinement order).
    pub fn check(&self) -> Result<(), RulesError> {
        let (m, h) = (self.condition.mach, self.condition.altitude_m);
        let mut points = vec![(0.5 * (m.lo + m.hi), 0.5 * (h.lo + h.hi))];
        for mach in [m.lo, m.hi] {
            for alt in [h.lo, h.hi] {
                points.push((mach, alt));
            }
        }
        for (mach, altitude_m) in points {
            self.evaluate(&FlowCondition { mach, altitude_m, length_m: 30.0, yplus: 1.0 })?;
        }
        Ok(())
    }
}

/// Orders a part's settings (indices into [`Key::ALL`]) so each comes after the settings
/// it uses. A cycle is an error carrying the settings caught in it, in [`Key::ALL`] order.
pub(super) fn setting_order(settings: &[Setting; 4]) -> Result<Vec<usize>, Vec<Key>> {
    let uses: Vec<Vec<usize>> = settings
        .iter()
        .map(|s| s.expr.variables().iter().filter_map(|(n, _)| Key::ALL.iter().position(|k| k.name() == n)).collect())
        .collect();
    let mut order = vec![];
    while order.len() < settings.len() {
        let ready = (0..settings.len()).find(|i| !order.contains(i) && uses[*i].iter().all(|u| order.contains(u)));
        match ready {
            Some(i) => order.push(i),
            None => return Err((0..settings.len()).filter(|i| !order.contains(i)).map(|i| Key::ALL[i]).collect()),
        }
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rules::{parse_rule_set, Part};

    #[test]
    fn settings_are_evaluated_after_those_they_use() {
        let src = include_str!("../../../../../examples/rules/fun3d-des.yaml")
            .replace("growth_rate: 1.1\n", "growth_rate: 1 + collision_buffer / 20\n");
        let set = parse_rule_set(&src, "x.yaml").unwrap();
        let s = set.evaluate(&FlowCondition::paper()).unwrap();
        assert!((s.part(Part::Wing).growth_rate - 1.1).abs() < 1e-12);
    }
}
