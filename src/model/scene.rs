//! Scene files: a user-given initial state (ego, cars with their hidden driver parameters) as
//! JSON, validated field by field, for `coopmerge rollout` and for tests.
//!
//! ```json
//! {"ego":{"lane":"merge","s":35.0,"v":5.0,"a":0.0},
//!  "cars":[{"s":85.0,"v":4.9,"cooperation":1.0,"desired_speed":5.0}],
//!  "observe_cooperation":false}
//! ```

use crate::model::action::{EGO_MAX_ACCELERATION, EGO_MAX_DECELERATION};
use crate::model::config::MAX_CARS;
use crate::model::geometry::{Lane, MERGE_LANE_LENGTH, ROAD_END};
use crate::model::scenario::{Ego, Scenario};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A scene file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("cannot read scene file {path}: {cause}")]
    Io {
        path: String,
        /// the I/O error, in the message (not a `source()`: the message is whole on its own)
        cause: std::io::Error,
    },
    #[error("invalid scene file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("scene field `{field}` = {value}: {allowed}")]
    Invalid {
        field: String,
        value: String,
        allowed: String,
    },
}

/// The ego of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoSpec {
    pub lane: Lane,
    /// arc length along its lane, m
    pub s: f64,
    /// speed, m/s
    pub v: f64,
    /// current acceleration, m/s²
    #[serde(default)]
    pub a: f64,
}

/// A main-lane car of a scene (ids follow the list order, from 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarSpec {
    /// main-lane arc length, m
    pub s: f64,
    /// speed, m/s
    pub v: f64,
    /// cooperation level in [0, 1]
    pub cooperation: f64,
    /// desired speed, m/s
    pub desired_speed: f64,
}

/// A scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub ego: EgoSpec,
    #[serde(default)]
    pub cars: Vec<CarSpec>,
    /// show true cooperation levels in the observation (RL (FO))
    #[serde(default)]
    pub observe_cooperation: bool,
}

fn check(field: impl Into<String>, value: f64, ok: bool, allowed: &str) -> Result<(), SceneError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(SceneError::Invalid {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.to_string(),
        })
    }
}

impl SceneFile {
    /// Parse and validate JSON text.
    pub fn from_json(text: &str, origin: &str) -> Result<Self, SceneError> {
        let scene: SceneFile = serde_json::from_str(text).map_err(|e| SceneError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        scene.validate()?;
        Ok(scene)
    }

    /// Load and validate a scene file.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|cause| SceneError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// Check every field against its physical range.
    pub fn validate(&self) -> Result<(), SceneError> {
        let e = &self.ego;
        let s_max = match e.lane {
            Lane::Merge => MERGE_LANE_LENGTH,
            Lane::Main => ROAD_END,
        };
        check(
            "ego.s",
            e.s,
            (0.0..=s_max).contains(&e.s),
            &format!("must be in [0, {s_max}] m on the {:?} lane", e.lane),
        )?;
        check("ego.v", e.v, e.v >= 0.0, "must be a speed >= 0 m/s")?;
        check(
            "ego.a",
            e.a,
            (EGO_MAX_DECELERATION..=EGO_MAX_ACCELERATION).contains(&e.a),
            "must be in [-4, 3.5] m/s²",
        )?;
        if self.cars.len() > MAX_CARS {
            return Err(SceneError::Invalid {
                field: "cars".into(),
                value: format!("{} cars", self.cars.len()),
                allowed: format!("at most {MAX_CARS} cars"),
            });
        }
        for (k, c) in self.cars.iter().enumerate() {
            check(
                format!("cars[{k}].s"),
                c.s,
                (0.0..=ROAD_END).contains(&c.s),
                "must be in [0, 150] m",
            )?;
            check(
                format!("cars[{k}].v"),
                c.v,
                c.v >= 0.0,
                "must be a speed >= 0 m/s",
            )?;
            check(
                format!("cars[{k}].cooperation"),
                c.cooperation,
                (0.0..=1.0).contains(&c.cooperation),
                "must be in [0, 1]",
            )?;
            check(
                format!("cars[{k}].desired_speed"),
                c.desired_speed,
                c.desired_speed > 0.0,
                "must be a speed > 0 m/s",
            )?;
        }
        Ok(())
    }

    /// The scene as a scenario at step 0.
    pub fn to_scenario(&self) -> Scenario {
        let e = &self.ego;
        let cars: Vec<_> = self
            .cars
            .iter()
            .map(|c| (c.s, c.v, c.cooperation, c.desired_speed))
            .collect();
        Scenario::with_cars(
            Ego {
                lane: e.lane,
                s: e.s,
                v: e.v,
                a: e.a,
            },
            &cars,
        )
    }
}
