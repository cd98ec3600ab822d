//! The tracker settings of MODEL.md section 6 and their one validation.
//!
//! Defaults come from the weights' metadata ([`Config::from_metadata`]);
//! every surface that changes them (the CLI's flags, the C API's
//! `autoselect_config`, Python keywords, a record's header) says so as
//! [`ConfigOverrides`], whose `None` always means "keep the default", and
//! every result goes through [`Config::validate`], so a value is accepted
//! or refused the same way wherever it comes from.

use std::collections::BTreeMap;

use crate::limits;

/// Tracker settings: defaults from the weights' metadata, each overridable
/// at run time.
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// H, the number of boxes a tracklet keeps.
    pub history: usize,
    pub lambda_threshold: f32,
    /// Manual score threshold of `selection = "none"`; `None` keeps all.
    pub score_threshold: Option<f32>,
    /// Bird's-eye-view gate for GNN edges in metres; `None` joins all pairs.
    pub edge_gate_m: Option<f32>,
    pub affinity_threshold: f32,
    pub min_hits: u32,
    pub max_age: u32,
    /// S, the side of image crops.
    pub crop_size: usize,
    /// P, the points per LiDAR crop.
    pub num_points: usize,
    /// (v2) What the selection decides: which detections take part at all,
    /// or only which may start a tracklet.
    pub selection_gates: SelectionGates,
    /// (v2) The score reported with a track.
    pub report_score: ReportScore,
}

/// `selection_gates` (MODEL.md section 6, version 2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SelectionGates {
    /// Only kept detections enter the graph, match, start or report (v1).
    #[default]
    All,
    /// Every detection enters the graph and may continue a tracklet; only
    /// kept ones left unmatched start tracklets.
    Births,
}

/// `report_score` (MODEL.md section 6, version 2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ReportScore {
    /// The detector's score.
    #[default]
    Detection,
    /// The detection's `lambda_j` (instance selection only).
    Lambda,
}

/// The word lists of the settings spelled as words (metadata, CLI,
/// records store the index): `NAMES` in declaration order, `parse`,
/// `from_index` and `name`.
macro_rules! spelled_setting {
    ($setting:ident { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $setting {
            /// The metadata spellings, in declaration order.
            pub const NAMES: [&'static str; [$($name),+].len()] = [$($name),+];
            const ALL: [$setting; [$($name),+].len()] = [$($setting::$variant),+];

            pub fn parse(text: &str) -> Option<Self> {
                let index = Self::NAMES.iter().position(|&n| n == text)?;
                Some(Self::ALL[index])
            }

            /// The value at `index` of `NAMES`.
            pub fn from_index(index: usize) -> Option<Self> {
                Self::ALL.get(index).copied()
            }

            pub fn name(self) -> &'static str {
                Self::NAMES[self as usize]
            }
        }
    };
}

spelled_setting!(SelectionGates { All => "all", Births => "births" });
spelled_setting!(ReportScore { Detection => "detection", Lambda => "lambda" });

impl Default for Config {
    /// The contract's defaults (Car; paper sizes for crops).
    fn default() -> Self {
        Config {
            history: 5,
            lambda_threshold: 0.1,
            score_threshold: None,
            edge_gate_m: None,
            affinity_threshold: 0.5,
            min_hits: 3,
            max_age: 2,
            crop_size: 84,
            num_points: 512,
            selection_gates: SelectionGates::All,
            report_score: ReportScore::Detection,
        }
    }
}

/// Changes to a [`Config`]; `None` keeps the value it is applied to. For
/// the two optional settings, `Some(None)` removes the threshold or gate.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ConfigOverrides {
    pub history: Option<usize>,
    pub lambda_threshold: Option<f32>,
    pub score_threshold: Option<Option<f32>>,
    pub edge_gate_m: Option<Option<f32>>,
    pub affinity_threshold: Option<f32>,
    pub min_hits: Option<u32>,
    pub max_age: Option<u32>,
    pub crop_size: Option<usize>,
    pub num_points: Option<usize>,
    pub selection_gates: Option<SelectionGates>,
    pub report_score: Option<ReportScore>,
}

/// A setting that is out of range, named by its metadata key.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("config `{key}`: {problem}")]
pub struct ConfigError {
    pub key: &'static str,
    pub problem: String,
}

impl ConfigError {
    fn new(key: &'static str, problem: impl Into<String>) -> Self {
        ConfigError {
            key,
            problem: problem.into(),
        }
    }
}

impl Config {
    /// The defaults a weights file's `__metadata__` gives (absent keys keep
    /// the contract's defaults), validated. The version-2 keys are refused
    /// unless the map says `"version": "2"`.
    pub fn from_metadata(map: &BTreeMap<String, String>) -> Result<Config, ConfigError> {
        fn parse<T: std::str::FromStr>(
            map: &BTreeMap<String, String>,
            key: &'static str,
        ) -> Result<Option<T>, ConfigError> {
            map.get(key)
                .map(|v| {
                    v.trim().parse().map_err(|_| {
                        ConfigError::new(
                            key,
                            format!("`{v}` is not a valid {}", std::any::type_name::<T>()),
                        )
                    })
                })
                .transpose()
        }
        fn choice<T>(
            map: &BTreeMap<String, String>,
            key: &'static str,
            parse: fn(&str) -> Option<T>,
            names: &[&str],
        ) -> Result<Option<T>, ConfigError> {
            let Some(text) = map.get(key) else {
                return Ok(None);
            };
            if map.get("version").map(String::as_str) != Some("2") {
                return Err(ConfigError::new(key, "a version-2 key in a version-1 file"));
            }
            parse(text).map(Some).ok_or_else(|| {
                ConfigError::new(key, format!("`{text}` is not one of {}", names.join(", ")))
            })
        }
        let overrides = ConfigOverrides {
            history: parse(map, "history")?,
            lambda_threshold: parse(map, "lambda_threshold")?,
            score_threshold: parse(map, "score_threshold")?.map(Some),
            edge_gate_m: parse(map, "edge_gate_m")?.map(Some),
            affinity_threshold: parse(map, "affinity_threshold")?,
            min_hits: parse(map, "min_hits")?,
            max_age: parse(map, "max_age")?,
            crop_size: parse(map, "crop_size")?,
            num_points: parse(map, "num_points")?,
            selection_gates: choice(
                map,
                "selection_gates",
                SelectionGates::parse,
                &SelectionGates::NAMES,
            )?,
            report_score: choice(map, "report_score", ReportScore::parse, &ReportScore::NAMES)?,
        };
        Config::default().with_overrides(&overrides)
    }

    /// This config with `overrides` applied, validated.
    pub fn with_overrides(&self, overrides: &ConfigOverrides) -> Result<Config, ConfigError> {
        let o = overrides;
        let config = Config {
            history: o.history.unwrap_or(self.history),
            lambda_threshold: o.lambda_threshold.unwrap_or(self.lambda_threshold),
            score_threshold: o.score_threshold.unwrap_or(self.score_threshold),
            edge_gate_m: o.edge_gate_m.unwrap_or(self.edge_gate_m),
            affinity_threshold: o.affinity_threshold.unwrap_or(self.affinity_threshold),
            min_hits: o.min_hits.unwrap_or(self.min_hits),
            max_age: o.max_age.unwrap_or(self.max_age),
            crop_size: o.crop_size.unwrap_or(self.crop_size),
            num_points: o.num_points.unwrap_or(self.num_points),
            selection_gates: o.selection_gates.unwrap_or(self.selection_gates),
            report_score: o.report_score.unwrap_or(self.report_score),
        };
        config.validate()?;
        Ok(config)
    }

    /// The one rule set every source of settings is held to.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // Sizes in 1..=limit before anything is sized from them
        // (`docs/limits.md`).
        for (key, value, limit) in [
            ("history", self.history, limits::MAX_HISTORY),
            ("crop_size", self.crop_size, limits::MAX_CROP_SIZE),
            ("num_points", self.num_points, limits::MAX_POINTS),
        ] {
            limits::check_size(value, limit).map_err(|p| ConfigError::new(key, p))?;
        }
        for (key, value) in [("min_hits", self.min_hits), ("max_age", self.max_age)] {
            limits::check_count(value as usize, limits::MAX_FRAME_COUNTER as usize)
                .map_err(|p| ConfigError::new(key, p))?;
        }
        for (key, value) in [
            ("lambda_threshold", Some(self.lambda_threshold)),
            ("affinity_threshold", Some(self.affinity_threshold)),
            ("score_threshold", self.score_threshold),
            ("edge_gate_m", self.edge_gate_m),
        ] {
            if value.is_some_and(|v| !v.is_finite()) {
                return Err(ConfigError::new(key, "must be finite"));
            }
        }
        if let Some(gate) = self.edge_gate_m.filter(|&g| g < 0.0) {
            return Err(ConfigError::new(
                "edge_gate_m",
                format!("{gate} is negative (no pair would ever be joined)"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metadata(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn absent_keys_keep_the_contract_defaults() {
        assert_eq!(
            Config::from_metadata(&metadata(&[("format", "autoselect-mot")])),
            Ok(Config::default())
        );
        let c = Config::from_metadata(&metadata(&[("max_age", "4"), ("edge_gate_m", "3.5")]));
        let c = c.unwrap();
        assert_eq!((c.max_age, c.edge_gate_m, c.min_hits), (4, Some(3.5), 3));
    }

    #[test]
    fn every_source_gets_the_same_rules() {
        let bad_gate = ConfigOverrides {
            edge_gate_m: Some(Some(-1.0)),
            ..Default::default()
        };
        let from_overrides = Config::default().with_overrides(&bad_gate).unwrap_err();
        let from_metadata = Config::from_metadata(&metadata(&[("edge_gate_m", "-1")])).unwrap_err();
        assert_eq!(from_overrides, from_metadata);
        assert_eq!(from_overrides.key, "edge_gate_m");
        for (key, value) in [
            ("history", "0"),
            ("num_points", "0"),
            ("affinity_threshold", "inf"),
            ("score_threshold", "NaN"),
            ("min_hits", "-1"),
            ("history", "many"),
        ] {
            let err = Config::from_metadata(&metadata(&[(key, value)])).unwrap_err();
            assert_eq!(err.key, key, "{key} = {value}");
        }
    }

    #[test]
    fn sizes_are_accepted_up_to_their_limits() {
        let err = Config::from_metadata(&metadata(&[("history", "65")])).unwrap_err();
        assert_eq!(
            (err.key, err.problem.as_str()),
            ("history", "65 exceeds the limit 64")
        );
        let at_limits = Config {
            history: limits::MAX_HISTORY,
            crop_size: limits::MAX_CROP_SIZE,
            num_points: limits::MAX_POINTS,
            max_age: limits::MAX_FRAME_COUNTER,
            edge_gate_m: Some(0.0),
            ..Config::default()
        };
        assert_eq!(at_limits.validate(), Ok(()));
    }

    #[test]
    fn version_2_keys_need_a_version_2_map() {
        for (key, value) in [("selection_gates", "births"), ("report_score", "lambda")] {
            let err =
                Config::from_metadata(&metadata(&[("version", "1"), (key, value)])).unwrap_err();
            assert_eq!(err.key, key);
            assert!(err.problem.contains("version-1"), "{err}");
        }
        let c = Config::from_metadata(&metadata(&[
            ("version", "2"),
            ("selection_gates", "births"),
            ("report_score", "lambda"),
        ]))
        .unwrap();
        assert_eq!(
            (c.selection_gates, c.report_score),
            (SelectionGates::Births, ReportScore::Lambda)
        );
        let err = Config::from_metadata(&metadata(&[("version", "2"), ("report_score", "tau")]))
            .unwrap_err();
        assert_eq!(err.key, "report_score");
        assert_eq!(SelectionGates::from_index(1), Some(SelectionGates::Births));
        assert_eq!(ReportScore::from_index(2), None);
        assert_eq!(ReportScore::Lambda.name(), "lambda");
    }

    #[test]
    fn overrides_set_and_remove_optional_settings() {
        let base = Config {
            score_threshold: Some(2.0),
            edge_gate_m: Some(5.0),
            ..Config::default()
        };
        let removed = base
            .with_overrides(&ConfigOverrides {
                score_threshold: Some(None),
                edge_gate_m: Some(None),
                max_age: Some(7),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(
            (
                removed.score_threshold,
                removed.edge_gate_m,
                removed.max_age
            ),
            (None, None, 7)
        );
        assert_eq!(base.with_overrides(&ConfigOverrides::default()), Ok(base));
    }
}
