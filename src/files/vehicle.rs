//! The vehicle file and the vertices file: TOML in, a validated
//! [`Vehicle`] out, with every error naming the file, the line and the key.

use crate::files::error::FileError;
use crate::model::vehicle::{Vehicle, Vertex};
use std::path::Path;

impl Vehicle {
    /// Reads and validates a vehicle file. Unknown keys, missing keys and
    /// non-physical values are rejected with the file, line, key and reason.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
            .map_err(|e| FileError::io(path, &e))?;
        Self::parse(path, &text)
    }

    /// Parses and validates the text of a vehicle file; `path` is only for
    /// the error messages.
    pub fn parse(path: &Path, text: &str) -> Result<Self, FileError> {
        let vehicle: Vehicle =
            toml::from_str(text).map_err(|e| FileError::from_toml(path, text, &e))?;
        vehicle.validate().map_err(|(section, key, reason)| {
            FileError::at_key(path, text, section, key, reason)
        })?;
        Ok(vehicle)
    }
}

/// Reads a vertices file: `[[vertex]]` tables, each with a `name` and
/// `[vertex.quarter_car]` / `[vertex.damper]` keys that override the base
/// vehicle, so a file lists only what differs (laden mass, tyre spread).
/// Every vertex is validated like a vehicle file; errors name the file, the
/// line and the vertex.
pub fn load_vertices(base: &Vehicle, path: &Path) -> Result<Vec<Vertex>, FileError> {
    let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
        .map_err(|e| FileError::io(path, &e))?;
    parse_vertices(base, path, &text)
}

/// Parses the text of a vertices file against `base` (see
/// [`load_vertices`]); `path` is only for the error messages.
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
        assert!(err.to_string().contains("in (0, "), "{err}");
        // And above the upper bound: a typo, not a vehicle.
        let text = shipped().replace("sprung_mass_kg = 243.2", "sprung_mass_kg = 1e300");
        let err = Vehicle::parse(Path::new("v.toml"), &text).unwrap_err();
        assert_eq!(err.line, Some(line));
        assert!(err.to_string().contains("1e4]"), "{err}");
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
