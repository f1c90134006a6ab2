//! Named scenario presets (`--preset`, issue 35): the main-lane start speeds under which the
//! paper's table is computed. The reference code's default is N(5, 1) m/s (spec 8.1), the value
//! it took on the day its results were committed; its pretrained networks were trained with
//! N(15, 1) (spec §0.1, Appendix B). docs/results.md ("Which start speeds") gives the evidence
//! for which one the paper's numbers fit; docs/scenario.md says which is the default and why.
//!
//! A preset sets its scenario keys after a `--config` file and before `--set`, as a typed flag
//! does, for `train`, `eval`, `reproduce` and `ablation` alike.

use crate::model::config::ScenarioConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// main-lane start speeds N(5, 1) m/s: the reference code's default (spec 8.1)
    Paper,
    /// main-lane start speeds N(15, 1) m/s: those the reference's pretrained networks were
    /// trained with (spec Appendix B)
    PaperV15,
}

impl Preset {
    pub const ALL: [Preset; 2] = [Preset::Paper, Preset::PaperV15];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::PaperV15 => "paper-v15",
        }
    }

    /// (main-lane start speed mean, standard deviation), m/s.
    pub fn start_speeds(self) -> (f64, f64) {
        match self {
            Preset::Paper => (5.0, 1.0),
            Preset::PaperV15 => (15.0, 1.0),
        }
    }

    /// The scenario keys it sets, as dotted keys under `scenario.` for a config with a
    /// `[scenario]` table (run, reproduce and ablation configs).
    pub fn values(self) -> Vec<(&'static str, toml::Value)> {
        let (mean, std) = self.start_speeds();
        vec![
            ("scenario.initial_speed_mean", toml::Value::Float(mean)),
            ("scenario.initial_speed_std", toml::Value::Float(std)),
        ]
    }

    /// Set its keys in a scenario config (`eval`, whose config is the scenario itself).
    pub fn apply(self, cfg: &mut ScenarioConfig) {
        (cfg.initial_speed_mean, cfg.initial_speed_std) = self.start_speeds();
    }

    /// The preset whose keys `cfg` has, if one has them: reports name their setting by it.
    pub fn of(cfg: &ScenarioConfig) -> Option<Preset> {
        Preset::ALL
            .into_iter()
            .find(|p| p.start_speeds() == (cfg.initial_speed_mean, cfg.initial_speed_std))
    }
}

/// The start speeds and IDM variant of a scenario in words, for reports.
pub fn describe(cfg: &ScenarioConfig) -> String {
    let preset = Preset::of(cfg).map_or(String::new(), |p| format!(" (preset `{}`)", p.name()));
    // The config's own spelling of the variant (its serde name).
    let gap = serde_json::to_value(cfg.idm_negative_gap)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_else(|| format!("{:?}", cfg.idm_negative_gap));
    format!(
        "main-lane start speeds N({}, {}) m/s{preset}, IDM negative gap `{gap}`",
        cfg.initial_speed_mean, cfg.initial_speed_std,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::overrides::{tree_of, Sources};

    #[test]
    fn the_setting_names_the_idm_variant_by_its_config_name() {
        let mut cfg = ScenarioConfig::default();
        assert!(describe(&cfg).ends_with("IDM negative gap `formula`"));
        cfg.idm_negative_gap = crate::model::config::NegativeGap::Brake;
        assert!(describe(&cfg).ends_with("IDM negative gap `brake`"));
    }

    #[test]
    fn names_round_trip_and_unknown_ones_are_refused() {
        // The flags read presets by their serde names (`enum_of`, the CLI's `enum_arg`).
        use crate::experiment::env_args::enum_of;
        for p in Preset::ALL {
            assert_eq!(enum_of::<Preset>("preset", p.name()).unwrap(), p);
        }
        let e = enum_of::<Preset>("preset", "paper-v5")
            .unwrap_err()
            .to_string();
        assert!(e.contains("paper-v15"), "{e}");
    }

    #[test]
    fn values_and_apply_set_the_same_scenario() {
        #[derive(serde::Deserialize)]
        struct WithScenario {
            scenario: ScenarioConfig,
        }
        for p in Preset::ALL {
            let tree = toml::Value::Table(
                [(
                    "scenario".to_string(),
                    tree_of(&ScenarioConfig {
                        initial_speed_mean: 9.0,
                        initial_speed_std: 3.0,
                        ..Default::default()
                    }),
                )]
                .into_iter()
                .collect(),
            );
            let via_values: WithScenario = Sources {
                values: p.values(),
                ..Sources::default()
            }
            .resolve(tree, "test")
            .unwrap();
            let mut applied = ScenarioConfig::default();
            p.apply(&mut applied);
            assert_eq!(via_values.scenario, applied);
            assert_eq!(Preset::of(&applied), Some(p));
        }
        // The default scenario is the `paper` preset's.
        assert_eq!(Preset::of(&ScenarioConfig::default()), Some(Preset::Paper));
    }
}
