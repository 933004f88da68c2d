//! A flow condition and the quantities derived from it that rules may use: the standard
//! atmosphere at the altitude, free-stream velocity, Reynolds number on the reference
//! length, flat-plate skin friction and the wall spacing for a target y+.
//!
//! Skin friction: Schlichting's turbulent flat-plate correlation for the local
//! coefficient, Cf = (2 log10(Re_x) - 0.65)^-2.3 (valid for Re_x up to about 1e9),
//! taken at x = the reference length. The first cell height for a target y+ is then
//! y = y+ nu / u_tau, with u_tau = sqrt(tau_w / rho) and tau_w = 0.5 Cf rho U^2.

use super::atmosphere::Atmosphere;
use super::RulesError;
use indexmap::IndexMap;
use serde::Serialize;

/// What a rule set is evaluated for: free stream and aircraft scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FlowCondition {
    pub mach: f64,
    pub altitude_m: f64,
    /// Reference length (the aircraft's physical length), m.
    pub length_m: f64,
    /// Target y+ of the first cell.
    pub yplus: f64,
}

impl FlowCondition {
    /// The paper's case: sea level, Mach 0.65, a 30 m aircraft, y+ = 1.
    pub fn paper() -> FlowCondition {
        FlowCondition { mach: 0.65, altitude_m: 0.0, length_m: 30.0, yplus: 1.0 }
    }

    /// Checks the condition and derives the flow quantities.
    pub fn derive(&self) -> Result<Derived, RulesError> {
        let positive = |v: f64, what: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(RulesError::Condition(format!("{what} must be a positive number, got {v}")))
            }
        };
        positive(self.mach, "Mach number")?;
        positive(self.length_m, "the reference length (m)")?;
        positive(self.yplus, "the target y+")?;
        let atm = Atmosphere::at(self.altitude_m)?;
        let velocity = self.mach * atm.speed_of_sound;
        let nu = atm.kinematic_viscosity();
        let reynolds = velocity * self.length_m / nu;
        let cf = skin_friction(reynolds)?;
        let tau_w = 0.5 * cf * atm.density * velocity * velocity;
        let u_tau = (tau_w / atm.density).sqrt();
        Ok(Derived {
            temperature: atm.temperature,
            pressure: atm.pressure,
            rho: atm.density,
            mu: atm.viscosity,
            nu,
            a: atm.speed_of_sound,
            velocity,
            reynolds,
            cf,
            tau_w,
            u_tau,
            wall_spacing: self.yplus * nu / u_tau,
        })
    }
}

/// Flow quantities derived from a [`FlowCondition`] (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Derived {
    /// K
    pub temperature: f64,
    /// Pa
    pub pressure: f64,
    /// Density, kg/m^3.
    pub rho: f64,
    /// Dynamic viscosity, Pa s.
    pub mu: f64,
    /// Kinematic viscosity, m^2/s.
    pub nu: f64,
    /// Speed of sound, m/s.
    pub a: f64,
    /// Free-stream velocity, m/s.
    pub velocity: f64,
    /// Reynolds number on the reference length.
    pub reynolds: f64,
    /// Schlichting flat-plate skin-friction coefficient at Re.
    pub cf: f64,
    /// Wall shear stress, Pa.
    pub tau_w: f64,
    /// Friction velocity, m/s.
    pub u_tau: f64,
    /// First cell height for the target y+, m.
    pub wall_spacing: f64,
}

impl Derived {
    /// Each quantity with its name in rule expressions and its unit ("1": dimensionless).
    pub fn entries(&self) -> [(&'static str, f64, &'static str); 12] {
        [
            ("temperature", self.temperature, "K"),
            ("pressure", self.pressure, "Pa"),
            ("rho", self.rho, "kg/m^3"),
            ("mu", self.mu, "Pa s"),
            ("nu", self.nu, "m^2/s"),
            ("a", self.a, "m/s"),
            ("velocity", self.velocity, "m/s"),
            ("reynolds", self.reynolds, "1"),
            ("cf", self.cf, "1"),
            ("tau_w", self.tau_w, "Pa"),
            ("u_tau", self.u_tau, "m/s"),
            ("wall_spacing", self.wall_spacing, "m"),
        ]
    }
}

/// Schlichting's turbulent flat-plate local skin-friction coefficient at Reynolds number
/// `re_x`; below Re 1e5 (where 2 log10 Re - 0.65 nears zero and the flow would not be
/// turbulent anyway) the correlation is meaningless, so it is an error.
pub fn skin_friction(re_x: f64) -> Result<f64, RulesError> {
    if !(re_x.is_finite() && re_x >= 1e5) {
        return Err(RulesError::Condition(format!(
            "Reynolds number {re_x:.4e} is below the range of the turbulent skin-friction correlation (1e5 and up)"
        )));
    }
    Ok((2.0 * re_x.log10() - 0.65).powf(-2.3))
}

/// The built-in named quantities of rule expressions for `flow`, in a stable order.
pub fn variables(flow: &FlowCondition, derived: &Derived) -> IndexMap<String, f64> {
    let mut v = IndexMap::new();
    v.insert("mach".to_string(), flow.mach);
    v.insert("altitude_m".to_string(), flow.altitude_m);
    v.insert("length_m".to_string(), flow.length_m);
    v.insert("yplus".to_string(), flow.yplus);
    for (name, value, _) in derived.entries() {
        v.insert(name.to_string(), value);
    }
    v.insert("pi".to_string(), std::f64::consts::PI);
    v
}

/// Names of the built-in quantities, as [`variables`] makes them (for checking rule files
/// without a condition).
pub const VARIABLE_NAMES: [&str; 17] = [
    "mach",
    "altitude_m",
    "length_m",
    "yplus",
    "temperature",
    "pressure",
    "rho",
    "mu",
    "nu",
    "a",
    "velocity",
    "reynolds",
    "cf",
    "tau_w",
    "u_tau",
    "wall_spacing",
    "pi",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variable_names_match_the_variables() {
        let f = FlowCondition::paper();
        let v = variables(&f, &f.derive().unwrap());
        assert_eq!(v.keys().map(String::as_str).collect::<Vec<_>>(), VARIABLE_NAMES);
    }

    #[test]
    fn low_reynolds_is_an_error() {
        assert!(skin_friction(5e4).is_err());
        assert!(skin_friction(1e6).unwrap() > 0.0);
    }
}
