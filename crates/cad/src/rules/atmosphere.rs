//! The International Standard Atmosphere (ISO 2533 / ICAO) from 2 km below sea level through
//! the troposphere (lapse rate 6.5 K/km to 11 km) and the isothermal layer (216.65 K to
//! 20 km), at geopotential altitude. Viscosity follows Sutherland's law.

use super::RulesError;
use serde::Serialize;

/// Sea-level temperature, K.
pub const T0: f64 = 288.15;
/// Sea-level pressure, Pa.
pub const P0: f64 = 101_325.0;
/// Tropospheric lapse rate, K/m.
pub const LAPSE: f64 = 0.0065;
/// Standard gravity, m/s^2.
pub const G0: f64 = 9.80665;
/// Specific gas constant of dry air, J/(kg K).
pub const R_AIR: f64 = 287.052_87;
/// Ratio of specific heats of air.
pub const GAMMA: f64 = 1.4;
/// Tropopause altitude, m.
pub const TROPOPAUSE_M: f64 = 11_000.0;
/// The altitudes this model covers, m.
pub const MIN_ALTITUDE_M: f64 = -2_000.0;
pub const MAX_ALTITUDE_M: f64 = 20_000.0;
/// Sutherland's law constants for air: reference viscosity coefficient and temperature.
const SUTHERLAND_BETA: f64 = 1.458e-6;
const SUTHERLAND_S: f64 = 110.4;

/// The state of the standard atmosphere at one altitude (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Atmosphere {
    pub altitude_m: f64,
    /// K
    pub temperature: f64,
    /// Pa
    pub pressure: f64,
    /// kg/m^3
    pub density: f64,
    /// Dynamic viscosity, Pa s.
    pub viscosity: f64,
    /// Speed of sound, m/s.
    pub speed_of_sound: f64,
}

impl Atmosphere {
    /// The ISA at `altitude_m`; outside [-2 km, 20 km] the model does not apply.
    pub fn at(altitude_m: f64) -> Result<Atmosphere, RulesError> {
        if !(MIN_ALTITUDE_M..=MAX_ALTITUDE_M).contains(&altitude_m) {
            return Err(RulesError::Condition(format!(
                "altitude {altitude_m} m is outside the standard atmosphere this tool models \
                 ({MIN_ALTITUDE_M} to {MAX_ALTITUDE_M} m)"
            )));
        }
        let exponent = G0 / (LAPSE * R_AIR);
        let t11 = T0 - LAPSE * TROPOPAUSE_M;
        let (temperature, pressure) = if altitude_m <= TROPOPAUSE_M {
            let t = T0 - LAPSE * altitude_m;
            (t, P0 * (t / T0).powf(exponent))
        } else {
            let p11 = P0 * (t11 / T0).powf(exponent);
            (t11, p11 * (-G0 * (altitude_m - TROPOPAUSE_M) / (R_AIR * t11)).exp())
        };
        Ok(Atmosphere {
            altitude_m,
            temperature,
            pressure,
            density: pressure / (R_AIR * temperature),
            viscosity: sutherland(temperature),
            speed_of_sound: (GAMMA * R_AIR * temperature).sqrt(),
        })
    }

    /// Kinematic viscosity, m^2/s.
    pub fn kinematic_viscosity(&self) -> f64 {
        self.viscosity / self.density
    }
}

/// Dynamic viscosity of air at temperature `t` (K), Pa s.
pub fn sutherland(t: f64) -> f64 {
    SUTHERLAND_BETA * t.powf(1.5) / (t + SUTHERLAND_S)
}
