//! The autopilot's parameters that decide whether our estimates are used safely, read back at
//! start-up (PARAM_REQUEST_READ by name) and compared with what `config/ardupilot-extnav.parm`
//! and `config/px4-extvision.params` set. Pure: it asks, PARAM_VALUE answers come in, and one
//! finding per parameter goes out; it never holds anything else up.
//!
//! ArduPilot (EK3_SRCn for the vision source set n):
//! - `VISO_TYPE` = 1 (MAVLink): without a backend VISION_POSITION_ESTIMATE is dropped;
//! - `EK3_SRCn_POSXY` = 6 (ExternalNav), `EK3_SRCn_VELXY` = 0 and `EK3_SRCn_VELZ` = 0 (the
//!   camera measures no velocity), `EK3_SRCn_POSZ` = 1 (baro), `EK3_SRCn_YAW` = 1 (compass;
//!   the default 0 leaves no yaw source, AP_NavEKF_Source.cpp);
//! - `EK3_SRC_OPTIONS` bit 0 clear (FuseAllVelocities fuses GPS velocity on every set; it is
//!   the default before 4.7).
//!
//! PX4: `EKF2_EV_CTRL` bit 0 (horizontal position) set.

use super::apm::{self, MavAutopilot, MavMessage};
use super::vehicle::Target;

/// What a parameter must be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    Equals(f32),
    BitClear(u32),
    BitSet(u32),
}

impl Rule {
    fn holds(self, v: f32) -> bool {
        match self {
            Rule::Equals(x) => (v - x).abs() < 1e-3,
            Rule::BitClear(b) => (v.round() as i64) & (1 << b) == 0,
            Rule::BitSet(b) => (v.round() as i64) & (1 << b) != 0,
        }
    }

    fn want(self) -> String {
        match self {
            Rule::Equals(x) => format!("{x}"),
            Rule::BitClear(b) => format!("bit {b} clear"),
            Rule::BitSet(b) => format!("bit {b} set"),
        }
    }
}

/// One parameter to check.
#[derive(Debug, Clone, PartialEq)]
pub struct Expected {
    pub name: String,
    pub rule: Rule,
    /// Why, for the log line.
    pub why: &'static str,
}

/// The verdict on one parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Finding {
    Ok {
        name: String,
        value: f32,
    },
    Wrong {
        name: String,
        value: f32,
        want: String,
        why: &'static str,
    },
    /// No PARAM_VALUE after every attempt.
    Unanswered {
        name: String,
    },
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Finding::Ok { name, value } => write!(f, "autopilot parameter {name} = {value}: ok"),
            Finding::Wrong {
                name,
                value,
                want,
                why,
            } => write!(
                f,
                "autopilot parameter {name} = {value}, should be {want}: {why}"
            ),
            Finding::Unanswered { name } => {
                write!(f, "autopilot parameter {name}: no PARAM_VALUE, not checked")
            }
        }
    }
}

/// Attempts per parameter, and their spacing, µs.
const ATTEMPTS: u32 = 3;
const RETRY_US: u64 = 2_000_000;

#[derive(Debug, Clone)]
struct Item {
    expected: Expected,
    attempts: u32,
    last_us: Option<u64>,
    done: bool,
}

/// The start-up parameter check.
#[derive(Debug, Clone)]
pub struct ParamCheck {
    items: Vec<Item>,
}

/// The parameters that matter on `autopilot` with vision on source set `vision_set`.
pub fn expected_for(autopilot: MavAutopilot, vision_set: u8) -> Vec<Expected> {
    let e = |name: String, rule, why| Expected { name, rule, why };
    if autopilot == MavAutopilot::MAV_AUTOPILOT_PX4 {
        return vec![e(
            "EKF2_EV_CTRL".into(),
            Rule::BitSet(0),
            "EKF2 fuses no external-vision position without it",
        )];
    }
    let n = vision_set;
    vec![
        e(
            "VISO_TYPE".into(),
            Rule::Equals(1.0),
            "1 (MAVLink) is needed for VISION_POSITION_ESTIMATE to be used (reboot after)",
        ),
        e(
            format!("EK3_SRC{n}_POSXY"),
            Rule::Equals(6.0),
            "the vision source set must take its position from ExternalNav",
        ),
        e(
            format!("EK3_SRC{n}_VELXY"),
            Rule::Equals(0.0),
            "the camera measures no velocity",
        ),
        e(
            format!("EK3_SRC{n}_VELZ"),
            Rule::Equals(0.0),
            "the camera measures no velocity",
        ),
        e(
            format!("EK3_SRC{n}_POSZ"),
            Rule::Equals(1.0),
            "height from the barometer (vision height wanders)",
        ),
        e(
            format!("EK3_SRC{n}_YAW"),
            Rule::Equals(1.0),
            "compass yaw (0 leaves the heading on the gyros)",
        ),
        e(
            "EK3_SRC_OPTIONS".into(),
            Rule::BitClear(0),
            "FuseAllVelocities keeps fusing GPS velocity on the vision set",
        ),
    ]
}

impl ParamCheck {
    /// A check of `expected`.
    pub fn new(expected: Vec<Expected>) -> ParamCheck {
        ParamCheck {
            items: expected
                .into_iter()
                .map(|expected| Item {
                    expected,
                    attempts: 0,
                    last_us: None,
                    done: false,
                })
                .collect(),
        }
    }

    /// Whether every parameter has a finding.
    pub fn finished(&self) -> bool {
        self.items.iter().all(|i| i.done)
    }

    /// Requests due at `t_us` (appended to `out`) and parameters given up on.
    pub fn poll(&mut self, t_us: u64, target: &Target, out: &mut Vec<MavMessage>) -> Vec<Finding> {
        let mut findings = Vec::new();
        for i in self.items.iter_mut().filter(|i| !i.done) {
            if i.last_us.is_some_and(|l| t_us < l + RETRY_US) {
                continue;
            }
            if i.attempts >= ATTEMPTS {
                i.done = true;
                findings.push(Finding::Unanswered {
                    name: i.expected.name.clone(),
                });
                continue;
            }
            i.attempts += 1;
            i.last_us = Some(t_us);
            out.push(MavMessage::PARAM_REQUEST_READ(
                apm::PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: target.system,
                    target_component: target.component,
                    param_id: i.expected.name.as_str().into(),
                },
            ));
        }
        findings
    }

    /// Take in a PARAM_VALUE from the target: the finding if it is one we asked for.
    pub fn on_param_value(&mut self, p: &apm::PARAM_VALUE_DATA) -> Option<Finding> {
        let name = p.param_id.to_str().unwrap_or("").trim_end_matches('\0');
        let item = self
            .items
            .iter_mut()
            .find(|i| !i.done && i.expected.name == name)?;
        item.done = true;
        let value = p.param_value;
        let e = &item.expected;
        Some(if e.rule.holds(value) {
            Finding::Ok {
                name: e.name.clone(),
                value,
            }
        } else {
            Finding::Wrong {
                name: e.name.clone(),
                value,
                want: e.rule.want(),
                why: e.why,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apm::MavType;

    fn target(autopilot: MavAutopilot) -> Target {
        Target {
            system: 1,
            component: 1,
            autopilot,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
        }
    }

    fn value(name: &str, v: f32) -> apm::PARAM_VALUE_DATA {
        apm::PARAM_VALUE_DATA {
            param_value: v,
            param_count: 900,
            param_index: 17,
            param_id: name.into(),
            param_type: apm::MavParamType::MAV_PARAM_TYPE_INT8,
        }
    }

    #[test]
    fn each_parameter_is_asked_for_by_name_and_judged() {
        let tg = target(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
        let mut c = ParamCheck::new(expected_for(tg.autopilot, 2));
        let mut out = Vec::new();
        assert!(c.poll(0, &tg, &mut out).is_empty());
        let names: Vec<String> = out
            .iter()
            .map(|m| match m {
                MavMessage::PARAM_REQUEST_READ(r) => {
                    assert_eq!(
                        (r.param_index, r.target_system, r.target_component),
                        (-1, 1, 1)
                    );
                    r.param_id.to_str().unwrap().to_string()
                }
                other => panic!("{other:?}"),
            })
            .collect();
        assert!(names.contains(&"EK3_SRC2_YAW".to_string()), "{names:?}");
        assert!(names.contains(&"VISO_TYPE".to_string()));
        // ArduPilot's defaults for set 2 (YAW 0) and for EK3_SRC_OPTIONS before 4.7 (1) fail.
        let f = c.on_param_value(&value("EK3_SRC2_YAW", 0.0)).unwrap();
        assert!(matches!(&f, Finding::Wrong { name, .. } if name == "EK3_SRC2_YAW"));
        assert!(
            f.to_string().contains("EK3_SRC2_YAW = 0, should be 1"),
            "{f}"
        );
        let f = c.on_param_value(&value("EK3_SRC_OPTIONS", 9.0)).unwrap();
        assert!(matches!(f, Finding::Wrong { .. }), "{f}");
        // Counter-checks: the right values pass; bit 3 alone leaves bit 0 clear.
        let mut c2 = ParamCheck::new(expected_for(tg.autopilot, 2));
        assert!(matches!(
            c2.on_param_value(&value("EK3_SRC2_YAW", 1.0)),
            Some(Finding::Ok { .. })
        ));
        assert!(matches!(
            c2.on_param_value(&value("EK3_SRC_OPTIONS", 8.0)),
            Some(Finding::Ok { .. })
        ));
        // A value not asked for, or answered twice, is no finding.
        assert!(c.on_param_value(&value("EK3_SRC2_YAW", 1.0)).is_none());
        assert!(c.on_param_value(&value("SERIAL1_BAUD", 57.0)).is_none());
    }

    #[test]
    fn unanswered_parameters_are_retried_then_reported() {
        let tg = target(MavAutopilot::MAV_AUTOPILOT_PX4);
        let mut c = ParamCheck::new(expected_for(tg.autopilot, 2));
        let mut out = Vec::new();
        let mut findings = Vec::new();
        for i in 0..20 {
            findings.extend(c.poll(i * 500_000, &tg, &mut out));
        }
        assert_eq!(out.len(), 3, "PX4: EKF2_EV_CTRL only, three attempts");
        assert_eq!(
            findings,
            vec![Finding::Unanswered {
                name: "EKF2_EV_CTRL".into()
            }]
        );
        assert!(c.finished());
    }
}
