//! Scenario configuration of `merge-v0`: every option of the simulator, whose `Default` is the
//! paper-era reference behaviour (spec sections 2, 4, 5.1, 8.1, 8.2, 13), loaded from TOML with
//! unknown keys and out-of-range values rejected.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The most main-lane cars one scenario can hold (the reference MDP's default `max_cars`).
pub const MAX_CARS: usize = 16;

/// The released scenario id. A change of behaviour gets a new id.
pub const SCENARIO_ID: &str = "merge-v0";

/// A configuration that cannot be used, with the key and what was allowed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config key `{key}` = {value}: {allowed}")]
    OutOfRange {
        key: &'static str,
        value: String,
        allowed: String,
    },
    #[error("cannot read config file {path}: {cause}")]
    Io {
        path: String,
        /// the I/O error, in the message (not a `source()`: the message is whole on its own)
        cause: std::io::Error,
    },
    #[error("invalid config file {path}: {message}")]
    Parse { path: String, message: String },
}

/// Main-lane traffic presets (spec 8.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Traffic {
    /// 10 to 14 cars, as every dense-traffic experiment of the reference.
    Dense,
    /// 5 to 12 cars, the paper's mixed traffic.
    Mixed,
}

impl Traffic {
    /// (min_cars, max_cars) of the preset.
    pub fn car_range(self) -> (usize, usize) {
        match self {
            Traffic::Dense => (10, 14),
            Traffic::Mixed => (5, 12),
        }
    }
}

/// The desired speeds the `Reference` and `Uniform` draws choose from, m/s (spec 8.1 step 6).
pub const DESIRED_SPEEDS: [f64; 3] = [4.0, 5.0, 6.0];
/// The reference code's weights of `DESIRED_SPEEDS` (spec 8.1 step 6).
pub const REFERENCE_DESIRED_SPEED_WEIGHTS: [f64; 3] = [0.2, 0.3, 0.5];

/// How each main-lane driver's desired speed is drawn (spec 8.1 step 6, paper-versus-code #8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum DesiredSpeed {
    /// {4, 5, 6} m/s with weights 0.2 / 0.3 / 0.5, as the reference code does (default).
    Reference,
    /// {4, 5, 6} m/s uniformly, as the paper's text states.
    Uniform,
    /// Every driver the same desired speed, m/s (the reference's `:fast` is 15).
    Constant(f64),
}

impl DesiredSpeed {
    /// One driver's desired speed, m/s (the draws of spec 8.1 step 6).
    pub fn sample(self, rng: &mut crate::rng::Rng) -> f64 {
        use rand::RngExt;
        match self {
            // The cumulative weights are 0.2 and 0.5 exactly, the reference's thresholds.
            DesiredSpeed::Reference => crate::rng::inverse_cdf(
                &DESIRED_SPEEDS,
                &REFERENCE_DESIRED_SPEED_WEIGHTS,
                rng.random(),
            ),
            DesiredSpeed::Uniform => DESIRED_SPEEDS[rng.random_range(0..3usize)],
            DesiredSpeed::Constant(v) => v,
        }
    }

    /// The desired speeds a driver can draw, m/s, with their probabilities.
    pub fn distribution(self) -> (Vec<f64>, Vec<f64>) {
        match self {
            DesiredSpeed::Reference => (
                DESIRED_SPEEDS.to_vec(),
                REFERENCE_DESIRED_SPEED_WEIGHTS.to_vec(),
            ),
            DesiredSpeed::Uniform => (DESIRED_SPEEDS.to_vec(), vec![1.0 / 3.0; 3]),
            DesiredSpeed::Constant(v) => (vec![v], vec![1.0]),
        }
    }

    /// The smallest desired speed a driver can draw, m/s.
    pub fn min(self) -> f64 {
        match self {
            DesiredSpeed::Reference | DesiredSpeed::Uniform => DESIRED_SPEEDS[0],
            DesiredSpeed::Constant(v) => v,
        }
    }

    /// The largest desired speed a driver can draw, m/s.
    pub fn max(self) -> f64 {
        match self {
            DesiredSpeed::Reference | DesiredSpeed::Uniform => DESIRED_SPEEDS[2],
            DesiredSpeed::Constant(v) => v,
        }
    }
}

/// How each main-lane driver's cooperation level c is drawn (spec 8.1 step 6, #9).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Cooperation {
    /// c uniform on {0, 1}: the paper-era `:random`, which produced the paper's numbers (default).
    BinaryUniform,
    /// c uniform on [0, 1], as the paper's text says.
    Uniform,
    /// c uniform on the 101-point grid {0, 0.01, ..., 1}: the reference's later HEAD `:random`.
    Grid,
    /// c = 0 with probability 0.9, c = 1 with probability 0.1 (the reference's `:binary`).
    Binary,
    /// Every driver the same level in [0, 1].
    Constant(f64),
}

impl Cooperation {
    /// The lowest and highest level a driver can draw.
    pub fn range(self) -> (f64, f64) {
        match self {
            Cooperation::Constant(c) => (c, c),
            _ => (0.0, 1.0),
        }
    }
}

/// What the IDM does with a negative bumper-to-bumper headway (spec 5.1, #39).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NegativeGap {
    /// Paper era (ADM v0.7.1): the ordinary formula, so g < 0 acts like |g| (default).
    #[default]
    Formula,
    /// ADM 0.7.12: brake at -d_max.
    Brake,
}

/// All options of the `merge-v0` scenario. `Default` is the paper-era reference behaviour on
/// dense traffic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// fewest main-lane cars of an episode (inclusive)
    pub min_cars: usize,
    /// most main-lane cars of an episode (inclusive); also the number of evenly spaced
    /// initial slots on [0, 150] m (spec 8.1 step 3)
    pub max_cars: usize,
    /// desired-speed distribution of the main-lane drivers
    pub desired_speed: DesiredSpeed,
    /// cooperation-level distribution of the main-lane drivers
    pub cooperation: Cooperation,
    /// mean initial speed of the main-lane cars, m/s
    pub initial_speed_mean: f64,
    /// standard deviation of the initial main-lane speeds, m/s
    pub initial_speed_std: f64,
    /// initial ego speed at the ramp start, m/s
    pub ego_initial_speed: f64,
    /// fewest burn-in steps (0.5 s each) before the ego appears
    pub burn_in_min: u32,
    /// most burn-in steps (inclusive)
    pub burn_in_max: u32,
    /// episode time limit, decision steps (truncation)
    pub time_limit: u32,
    /// reward for reaching the goal (s = 150 m on the main lane)
    pub goal_reward: f64,
    /// reward added on a collision (negative: a cost)
    pub collision_reward: f64,
    /// write each neighbour's true cooperation level into its observation slot (RL (FO))
    pub observe_cooperation: bool,
    /// IDM behaviour for a negative headway
    pub idm_negative_gap: NegativeGap,
    /// belief over the drivers' cooperation levels in the observation (belief RL); none when
    /// absent (`[belief]` table in TOML)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub belief: Option<BeliefConfig>,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        ScenarioConfig {
            min_cars: 10,
            max_cars: 14,
            desired_speed: DesiredSpeed::Reference,
            cooperation: Cooperation::BinaryUniform,
            initial_speed_mean: 5.0,
            initial_speed_std: 1.0,
            ego_initial_speed: 10.0,
            burn_in_min: 10,
            burn_in_max: 20,
            time_limit: 100,
            goal_reward: 1.0,
            collision_reward: -1.0,
            observe_cooperation: false,
            idm_negative_gap: NegativeGap::Formula,
            belief: None,
        }
    }
}

fn out_of_range(key: &'static str, value: impl ToString, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key,
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

fn finite(key: &'static str, x: f64) -> Result<(), ConfigError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, x, "must be a finite number"))
    }
}

impl ScenarioConfig {
    /// The default configuration with a traffic preset's car range.
    pub fn with_traffic(traffic: Traffic) -> Self {
        let mut c = ScenarioConfig::default();
        c.set_traffic(traffic);
        c
    }

    /// Set the car range from a preset.
    pub fn set_traffic(&mut self, traffic: Traffic) {
        let (lo, hi) = traffic.car_range();
        self.min_cars = lo;
        self.max_cars = hi;
    }

    /// Check every value; the error names the key and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.max_cars < 2 || self.max_cars > MAX_CARS {
            return Err(out_of_range(
                "max_cars",
                self.max_cars,
                &format!("must be in [2, {MAX_CARS}]"),
            ));
        }
        if self.min_cars > self.max_cars {
            return Err(out_of_range(
                "min_cars",
                self.min_cars,
                &format!("must be in [0, max_cars = {}]", self.max_cars),
            ));
        }
        match self.desired_speed {
            DesiredSpeed::Constant(v) if !(v.is_finite() && v > 0.0) => {
                return Err(out_of_range(
                    "desired_speed.constant",
                    v,
                    "must be a finite speed > 0 m/s",
                ));
            }
            _ => {}
        }
        match self.cooperation {
            Cooperation::Constant(c) if !(0.0..=1.0).contains(&c) => {
                return Err(out_of_range("cooperation.constant", c, "must be in [0, 1]"));
            }
            _ => {}
        }
        finite("initial_speed_mean", self.initial_speed_mean)?;
        if !(self.initial_speed_mean >= 0.0) {
            return Err(out_of_range(
                "initial_speed_mean",
                self.initial_speed_mean,
                "must be >= 0 m/s",
            ));
        }
        finite("initial_speed_std", self.initial_speed_std)?;
        if !(self.initial_speed_std >= 0.0) {
            return Err(out_of_range(
                "initial_speed_std",
                self.initial_speed_std,
                "must be >= 0 m/s",
            ));
        }
        finite("ego_initial_speed", self.ego_initial_speed)?;
        if !(self.ego_initial_speed >= 0.0) {
            return Err(out_of_range(
                "ego_initial_speed",
                self.ego_initial_speed,
                "must be >= 0 m/s",
            ));
        }
        if self.burn_in_min > self.burn_in_max {
            return Err(out_of_range(
                "burn_in_min",
                self.burn_in_min,
                &format!("must be <= burn_in_max = {}", self.burn_in_max),
            ));
        }
        if self.burn_in_max > 10_000 {
            return Err(out_of_range(
                "burn_in_max",
                self.burn_in_max,
                "must be <= 10000 steps",
            ));
        }
        if self.time_limit == 0 || self.time_limit > 1_000_000 {
            return Err(out_of_range(
                "time_limit",
                self.time_limit,
                "must be in [1, 1000000] steps",
            ));
        }
        if let Some(b) = &self.belief {
            if !(2..=101).contains(&b.grid_points) {
                return Err(out_of_range(
                    "belief.grid_points",
                    b.grid_points,
                    "must be in [2, 101]",
                ));
            }
        }
        finite("goal_reward", self.goal_reward)?;
        finite("collision_reward", self.collision_reward)?;
        Ok(())
    }

    /// Parse and validate a TOML document.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: ScenarioConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Load and validate a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|cause| ConfigError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The resolved configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a ScenarioConfig always serialises")
    }
}

// The belief options are scenario options (the `[belief]` table); the filters that use them
// live in `crate::belief`, which depends on this module and not the other way round.

/// How the belief enters the observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeliefEncoding {
    /// θ (or the grid posterior mean) of each present neighbour in its own cooperation slot of
    /// the spec 6.2 layout (6, 9, 12, 15); absent neighbours 0. The paper's belief input.
    Probability,
    /// The reference code's input (spec 7.5): 1{θ > 0.5} in the permuted slots front 6,
    /// merge 9, fore_main 12, rear_main 15; a slot whose neighbour is absent keeps its base
    /// value, which leaks the true level when `observe_cooperation` is on.
    Reference,
    /// The belief is tracked but not written into the observation.
    None,
}

/// Which filter tracks the belief.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    /// the reference filter over c ∈ {0, 1}
    Binary,
    /// a posterior over `grid_points` evenly spaced levels on [0, 1]
    Grid,
}

/// Belief options of the env (`[belief]` in a scenario config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BeliefConfig {
    pub encoding: BeliefEncoding,
    pub filter: FilterKind,
    /// number of cooperation levels of the grid filter, evenly spaced on [0, 1]
    pub grid_points: usize,
}

impl Default for BeliefConfig {
    fn default() -> Self {
        BeliefConfig {
            encoding: BeliefEncoding::Probability,
            filter: FilterKind::Binary,
            grid_points: 11,
        }
    }
}

/// The `--belief` choices of the CLI (serde names `probability`, `reference`, `grid`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeliefMode {
    /// binary filter, probability encoding (the paper's belief RL)
    Probability,
    /// binary filter, the reference code's encoding
    Reference,
    /// grid filter, posterior mean in the probability encoding
    Grid,
}

impl BeliefMode {
    pub fn config(self) -> BeliefConfig {
        let d = BeliefConfig::default();
        match self {
            BeliefMode::Probability => d,
            BeliefMode::Reference => BeliefConfig {
                encoding: BeliefEncoding::Reference,
                ..d
            },
            BeliefMode::Grid => BeliefConfig {
                filter: FilterKind::Grid,
                ..d
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_paper_era_dense_traffic() {
        let c = ScenarioConfig::default();
        assert_eq!((c.min_cars, c.max_cars), (10, 14));
        assert_eq!(c.cooperation, Cooperation::BinaryUniform);
        assert_eq!(c.idm_negative_gap, NegativeGap::Formula);
        c.validate().unwrap();
    }

    #[test]
    fn toml_round_trip_keeps_every_value() {
        let mut c = ScenarioConfig::with_traffic(Traffic::Mixed);
        c.cooperation = Cooperation::Constant(0.5);
        c.desired_speed = DesiredSpeed::Uniform;
        let back = ScenarioConfig::from_toml_str(&c.to_toml(), "test").unwrap();
        assert_eq!(back, c);
    }
}
