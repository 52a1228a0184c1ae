//! The vehicle file: quarter-car parameters (paper, Table 1) and MR damper
//! parameters (Table 2). Every tool reads the same file, so a vehicle or a
//! damper change is made once.

use crate::error::FileError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Standard gravity used for the normalised dynamic tyre load.
pub const GRAVITY_MPS2: f64 = 9.81;

/// Quarter-car parameters (Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuarterCarParams {
    pub sprung_mass_kg: f64,
    pub unsprung_mass_kg: f64,
    pub spring_stiffness_n_per_m: f64,
    pub tyre_stiffness_n_per_m: f64,
    pub tyre_damping_ns_per_m: f64,
    /// Mechanical suspension travel limit, |zs − zu| ≤ zmax.
    pub max_deflection_m: f64,
}

/// Parameters of the MR damper model of eq. (1) (Table 2) and its current range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MrDamperParams {
    /// a0: yield force at zero current.
    pub a0_n: f64,
    /// a1: yield force gained per ampere.
    pub a1_n_per_a: f64,
    /// a2: slope of the tanh in the hysteretic velocity.
    pub a2_s_per_m: f64,
    /// a3: viscous damping (c_mr).
    pub a3_ns_per_m: f64,
    /// V0/X0: ratio of the hysteretic critical velocity and displacement.
    pub v0_over_x0_per_s: f64,
    /// Lowest coil current the driver can command (normally 0 A).
    #[serde(default)]
    pub min_current_a: f64,
    /// Highest coil current the damper accepts.
    pub max_current_a: f64,
}

/// A whole vehicle file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub quarter_car: QuarterCarParams,
    pub damper: MrDamperParams,
}

impl Vehicle {
    /// The paper's vehicle: Table 1 and Table 2, current 0–1.8 A.
    pub fn paper() -> Self {
        Vehicle {
            quarter_car: QuarterCarParams {
                sprung_mass_kg: 243.2,
                unsprung_mass_kg: 28.5,
                spring_stiffness_n_per_m: 10_680.0,
                tyre_stiffness_n_per_m: 25_278.0,
                tyre_damping_ns_per_m: 3.65,
                max_deflection_m: 0.05,
            },
            damper: MrDamperParams {
                a0_n: 236.3,
                a1_n_per_a: 655.8,
                a2_s_per_m: 4.67,
                a3_ns_per_m: 343.1,
                v0_over_x0_per_s: 6.05,
                min_current_a: 0.0,
                max_current_a: 1.8,
            },
        }
    }

    /// Reads and validates a vehicle file. Unknown keys, missing keys and
    /// non-physical values are rejected with the file, line, key and reason.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = std::fs::read_to_string(path).map_err(|e| FileError::io(path, &e))?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Self, FileError> {
        let vehicle: Vehicle =
            toml::from_str(text).map_err(|e| FileError::from_toml(path, text, &e))?;
        vehicle.validate().map_err(|(section, key, reason)| {
            FileError::at_key(path, text, section, key, reason)
        })?;
        Ok(vehicle)
    }

    /// Physical plausibility: `(section, key, reason)` of the first violation.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str, String)> {
        let q = &self.quarter_car;
        let d = &self.damper;
        let positive = [
            ("quarter_car", "sprung_mass_kg", q.sprung_mass_kg),
            ("quarter_car", "unsprung_mass_kg", q.unsprung_mass_kg),
            (
                "quarter_car",
                "spring_stiffness_n_per_m",
                q.spring_stiffness_n_per_m,
            ),
            (
                "quarter_car",
                "tyre_stiffness_n_per_m",
                q.tyre_stiffness_n_per_m,
            ),
            ("quarter_car", "max_deflection_m", q.max_deflection_m),
            ("damper", "a2_s_per_m", d.a2_s_per_m),
            ("damper", "max_current_a", d.max_current_a),
        ];
        for (section, key, value) in positive {
            if !value.is_finite() || value <= 0.0 {
                return Err((
                    section,
                    key,
                    format!("must be a finite number > 0, got {value}"),
                ));
            }
        }
        let non_negative = [
            (
                "quarter_car",
                "tyre_damping_ns_per_m",
                q.tyre_damping_ns_per_m,
            ),
            ("damper", "a0_n", d.a0_n),
            ("damper", "a1_n_per_a", d.a1_n_per_a),
            ("damper", "a3_ns_per_m", d.a3_ns_per_m),
            ("damper", "v0_over_x0_per_s", d.v0_over_x0_per_s),
            ("damper", "min_current_a", d.min_current_a),
        ];
        for (section, key, value) in non_negative {
            if !value.is_finite() || value < 0.0 {
                return Err((
                    section,
                    key,
                    format!("must be a finite number >= 0, got {value}"),
                ));
            }
        }
        if d.min_current_a >= d.max_current_a {
            return Err((
                "damper",
                "min_current_a",
                format!("must be below max_current_a ({})", d.max_current_a),
            ));
        }
        Ok(())
    }

    /// Static tyre load (ms + mu)·g, the NDTL denominator.
    pub fn static_tyre_load_n(&self) -> f64 {
        (self.quarter_car.sprung_mass_kg + self.quarter_car.unsprung_mass_kg) * GRAVITY_MPS2
    }

    /// A stable fingerprint of the parameters, written into gain files so a
    /// gain can be traced to the vehicle it was made for.
    pub fn fingerprint(&self) -> String {
        use sha2::{Digest, Sha256};
        let canonical = toml::to_string(self).expect("vehicle serialises");
        let digest = Sha256::digest(canonical.as_bytes());
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }
}

/// One named parameter set of a `--vertices` file.
#[derive(Debug, Clone, PartialEq)]
pub struct Vertex {
    pub name: String,
    pub vehicle: Vehicle,
}

/// Reads a vertices file: `[[vertex]]` tables, each with a `name` and
/// `[vertex.quarter_car]` / `[vertex.damper]` keys that override the base
/// vehicle, so a file lists only what differs (laden mass, tyre spread).
/// Every vertex is validated like a vehicle file; errors name the file, the
/// line and the vertex.
pub fn load_vertices(base: &Vehicle, path: &Path) -> Result<Vec<Vertex>, FileError> {
    let text = std::fs::read_to_string(path).map_err(|e| FileError::io(path, &e))?;
    parse_vertices(base, path, &text)
}

pub fn parse_vertices(base: &Vehicle, path: &Path, text: &str) -> Result<Vec<Vertex>, FileError> {
    let table: toml::Table =
        toml::from_str(text).map_err(|e| FileError::from_toml(path, text, &e))?;
    // 1-based line of each `[[vertex]]` header, to point errors at a vertex.
    let headers: Vec<usize> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.trim().trim_start_matches('[').starts_with("vertex]]"))
        .map(|(i, _)| i + 1)
        .collect();
    let line_in_vertex = |index: usize, key: &str| -> Option<usize> {
        let start = *headers.get(index)?;
        let end = headers.get(index + 1).copied().unwrap_or(usize::MAX);
        text.lines()
            .enumerate()
            .skip(start)
            .take_while(|(i, _)| i + 1 < end)
            .find(|(_, l)| {
                l.split_once('=')
                    .is_some_and(|(lhs, _)| lhs.trim().trim_matches('"') == key)
            })
            .map(|(i, _)| i + 1)
            .or(Some(start))
    };
    for key in table.keys() {
        if key != "vertex" {
            return Err(FileError::at_key(
                path,
                text,
                "",
                key,
                "unknown key: a vertices file has only [[vertex]] tables",
            ));
        }
    }
    let Some(toml::Value::Array(entries)) = table.get("vertex") else {
        return Err(FileError::new(
            path,
            None,
            None,
            "no [[vertex]] tables: give at least one vehicle parameter set",
        ));
    };
    let base_value = toml::Value::try_from(base).expect("vehicle serialises");
    let mut out = Vec::new();
    for (index, entry) in entries.iter().enumerate() {
        let err = |key: &str, reason: String| {
            FileError::new(
                path,
                line_in_vertex(index, key.rsplit('.').next().unwrap_or(key)),
                Some(key),
                reason,
            )
        };
        let toml::Value::Table(entry) = entry else {
            return Err(err("vertex", "must be a table".into()));
        };
        let name = match entry.get("name") {
            Some(toml::Value::String(n)) => n.clone(),
            _ => {
                return Err(err(
                    "name",
                    format!("vertex {} needs a name = \"...\"", index + 1),
                ))
            }
        };
        let mut merged = base_value.clone();
        for (section, overrides) in entry {
            if section == "name" {
                continue;
            }
            let (Some(toml::Value::Table(target)), toml::Value::Table(overrides)) =
                (merged.get_mut(section), overrides)
            else {
                return Err(err(
                    section,
                    format!("unknown section in vertex '{name}': expected quarter_car or damper"),
                ));
            };
            for (key, value) in overrides {
                if !target.contains_key(key) {
                    return Err(err(
                        &format!("{section}.{key}"),
                        format!("unknown key in vertex '{name}'"),
                    ));
                }
                target.insert(key.clone(), value.clone());
            }
        }
        let vehicle: Vehicle = merged.try_into().map_err(|e: toml::de::Error| {
            err("vertex", format!("vertex '{name}': {}", e.message()))
        })?;
        vehicle.validate().map_err(|(section, key, reason)| {
            err(
                &format!("{section}.{key}"),
                format!("vertex '{name}': {reason}"),
            )
        })?;
        out.push(Vertex { name, vehicle });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/vehicle.toml"))
            .unwrap()
    }

    #[test]
    fn shipped_vehicle_file_is_the_paper_vehicle() {
        let v = Vehicle::parse(Path::new("vehicle.toml"), &shipped()).unwrap();
        assert_eq!(v, Vehicle::paper());
    }

    #[test]
    fn non_physical_mass_is_rejected_with_line_and_key() {
        let text = shipped().replace("sprung_mass_kg = 243.2", "sprung_mass_kg = -1.0");
        let err = Vehicle::parse(Path::new("v.toml"), &text).unwrap_err();
        let line = text
            .lines()
            .position(|l| l.starts_with("sprung_mass_kg"))
            .unwrap()
            + 1;
        assert_eq!(err.line, Some(line));
        assert_eq!(err.key.as_deref(), Some("quarter_car.sprung_mass_kg"));
        assert!(err.to_string().contains("> 0"), "{err}");
    }

    #[test]
    fn nan_and_zero_zmax_are_rejected() {
        let text = shipped().replace("max_deflection_m = 0.05", "max_deflection_m = nan");
        assert!(Vehicle::parse(Path::new("v.toml"), &text).is_err());
        let text = shipped().replace("max_deflection_m = 0.05", "max_deflection_m = 0.0");
        let err = Vehicle::parse(Path::new("v.toml"), &text).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("quarter_car.max_deflection_m"));
    }

    #[test]
    fn unknown_key_is_rejected_with_its_line() {
        let text = shipped().replace("[damper]", "[damper]\nsprung_mas = 3");
        let err = Vehicle::parse(Path::new("v.toml"), &text).unwrap_err();
        let line = text
            .lines()
            .position(|l| l.starts_with("sprung_mas "))
            .unwrap()
            + 1;
        assert_eq!(err.line, Some(line), "{err}");
        assert!(err.reason.contains("unknown field"), "{err}");
    }

    #[test]
    fn vertices_override_the_base_and_errors_point_at_the_line() {
        let base = Vehicle::paper();
        let text = "[[vertex]]\nname = \"laden\"\n[vertex.quarter_car]\nsprung_mass_kg = 320.0\n\n[[vertex]]\nname = \"stiff tyre\"\n[vertex.quarter_car]\ntyre_stiffness_n_per_m = 30000.0\n";
        let v = parse_vertices(&base, Path::new("v.toml"), text).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].vehicle.quarter_car.sprung_mass_kg, 320.0);
        assert_eq!(v[0].vehicle.quarter_car.unsprung_mass_kg, 28.5);
        assert_eq!(v[1].vehicle.quarter_car.tyre_stiffness_n_per_m, 30000.0);
        assert_eq!(v[1].vehicle.quarter_car.sprung_mass_kg, 243.2);

        let bad = text.replace("320.0", "-5.0");
        let err = parse_vertices(&base, Path::new("v.toml"), &bad).unwrap_err();
        assert_eq!(err.line, Some(4), "{err}");
        assert!(err.to_string().contains("laden"), "{err}");

        let typo = text.replace("tyre_stiffness_n_per_m", "tyre_stifness");
        let err = parse_vertices(&base, Path::new("v.toml"), &typo).unwrap_err();
        assert_eq!(err.line, Some(9), "{err}");
        assert!(err.reason.contains("unknown key"), "{err}");
    }
}
