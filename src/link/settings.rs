//! Settings of the MAVLink side: `[link]`, `[gnss]` and `[sender]` in the config.
//! `config/default.toml` documents every key with its unit.

use serde::{Deserialize, Serialize};

use crate::check::{AutoOr, Check};
use crate::error::Result;

use super::url::LinkUrl;

/// `[link]`: the connection to the autopilot and how groundcam presents itself on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkSettings {
    /// MAVLink URL used when `--mavlink` is not given.
    pub url: String,
    /// Our MAVLink system id: `"auto"` = the vehicle's (a companion shares its vehicle's
    /// system id), 1 until the vehicle's heartbeat is heard.
    pub system_id: AutoOr<u8>,
    /// Our component id (197 = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    pub component_id: u8,
    /// Autopilot system id: `"auto"` = the first autopilot heartbeat heard.
    pub target_system: AutoOr<u8>,
    /// Autopilot component id: `"auto"` = the component of that heartbeat.
    pub target_component: AutoOr<u8>,
    /// First reconnection delay after a serial device or TCP peer is lost, seconds.
    pub reconnect_initial_s: f64,
    /// Longest reconnection delay (the delay doubles up to this), seconds.
    pub reconnect_max_s: f64,
    /// A write that takes longer than this fails (a stalled serial line must not block the
    /// camera pipeline), milliseconds.
    pub write_timeout_ms: f64,
    /// No autopilot heartbeat for this long, then one again: treated as a reboot, seconds.
    pub reboot_gap_s: f64,
    /// Window over which stream rates are judged, and first retry delay of a request that
    /// did not help (the delay doubles up to 30 s), seconds.
    pub request_retry_s: f64,
    /// Rates asked for with MAV_CMD_SET_MESSAGE_INTERVAL once the autopilot is heard and
    /// again when a stream arrives at less than half of it, Hz.
    pub gps_raw_hz: f64,
    pub global_position_hz: f64,
    pub attitude_hz: f64,
    pub ekf_status_hz: f64,
    /// MAVLink 2 signing key file (64 hex digits); empty = no signing.
    pub signing_key_file: String,
    /// Signing link id stamped on our frames.
    pub signing_link_id: u8,
    /// With signing on, still accept unsigned and MAVLink 1 frames.
    pub signing_accept_unsigned: bool,
}

impl Default for LinkSettings {
    fn default() -> Self {
        LinkSettings {
            url: "udpin:0.0.0.0:14550".into(),
            system_id: AutoOr::Auto,
            component_id: 197,
            target_system: AutoOr::Auto,
            target_component: AutoOr::Auto,
            reconnect_initial_s: 0.1,
            reconnect_max_s: 2.0,
            write_timeout_ms: 50.0,
            reboot_gap_s: 3.0,
            request_retry_s: 2.0,
            gps_raw_hz: 5.0,
            global_position_hz: 10.0,
            attitude_hz: 20.0,
            ekf_status_hz: 2.0,
            signing_key_file: String::new(),
            signing_link_id: 0,
            signing_accept_unsigned: false,
        }
    }
}

impl LinkSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        LinkUrl::parse(&self.url).map_err(|e| c.fail("link.url", e.msg))?;
        for (key, v) in [
            ("link.system_id", self.system_id),
            ("link.target_system", self.target_system),
        ] {
            if v == AutoOr::Value(0) {
                return Err(c.fail(key, "0 is the broadcast id; use 1..=255 or \"auto\""));
            }
        }
        if self.component_id == 0 {
            return Err(c.fail("link.component_id", "0 is the broadcast id; use 1..=255"));
        }
        if self.target_component == AutoOr::Value(0) {
            return Err(c.fail("link.target_component", "use 1..=255 or \"auto\""));
        }
        c.range(
            "link.reconnect_initial_s",
            self.reconnect_initial_s,
            0.01,
            60.0,
        )?;
        c.range(
            "link.reconnect_max_s",
            self.reconnect_max_s,
            self.reconnect_initial_s,
            600.0,
        )?;
        c.range(
            "link.write_timeout_ms",
            self.write_timeout_ms,
            1.0,
            10_000.0,
        )?;
        c.range("link.reboot_gap_s", self.reboot_gap_s, 1.5, 600.0)?;
        c.range("link.request_retry_s", self.request_retry_s, 0.5, 60.0)?;
        c.range("link.gps_raw_hz", self.gps_raw_hz, 1.0, 50.0)?;
        c.range(
            "link.global_position_hz",
            self.global_position_hz,
            0.5,
            50.0,
        )?;
        c.range("link.attitude_hz", self.attitude_hz, 0.5, 100.0)?;
        c.range("link.ekf_status_hz", self.ekf_status_hz, 0.2, 50.0)
    }
}

/// Which receivers must be good for GNSS to count as good.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReceiverRule {
    /// Good while any receiver heard (GPS_RAW_INT, GPS2_RAW) passes every check: EKF3 with
    /// two receivers keeps navigating on the better one.
    Any,
    /// Only GPS_RAW_INT (the primary receiver) counts.
    Primary,
}

/// `[gnss]`: when GNSS counts as degraded (EKF3's pre-arm/in-flight GPS checks, DESIGN.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GnssSettings {
    /// Which receivers count.
    pub receivers: ReceiverRule,
    /// Lowest acceptable GPS fix type (0 none, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float,
    /// 6 RTK fixed).
    pub min_fix_type: u8,
    /// Largest acceptable horizontal accuracy (h_acc), metres.
    pub max_h_acc_m: f64,
    /// Largest acceptable vertical accuracy (v_acc), metres.
    pub max_v_acc_m: f64,
    /// Largest acceptable speed accuracy (vel_acc), m/s.
    pub max_vel_acc_mps: f64,
    /// Largest acceptable HDOP (eph / 100).
    pub max_hdop: f64,
    /// Fewest satellites.
    pub min_satellites: u8,
    /// Treat EKF_STATUS_REPORT's GPS-glitching flag (32768) as degraded.
    pub use_ekf_glitch: bool,
    /// A GPS stream silent this long is degraded, seconds.
    pub silence_s: f64,
    /// Bad reports must persist this long before GNSS is declared degraded, seconds.
    pub degrade_after_s: f64,
    /// Continuous good reports needed to declare GNSS good again, seconds (EKF3: 10 s).
    pub recover_after_s: f64,
}

impl Default for GnssSettings {
    fn default() -> Self {
        GnssSettings {
            receivers: ReceiverRule::Any,
            min_fix_type: 3,
            max_h_acc_m: 5.0,
            max_v_acc_m: 7.5,
            max_vel_acc_mps: 1.0,
            max_hdop: 2.5,
            min_satellites: 6,
            use_ekf_glitch: true,
            silence_s: 1.0,
            degrade_after_s: 0.3,
            recover_after_s: 10.0,
        }
    }
}

impl GnssSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        c.range("gnss.min_fix_type", self.min_fix_type as f64, 0.0, 6.0)?;
        c.positive("gnss.max_h_acc_m", self.max_h_acc_m)?;
        c.positive("gnss.max_v_acc_m", self.max_v_acc_m)?;
        c.positive("gnss.max_vel_acc_mps", self.max_vel_acc_mps)?;
        c.positive("gnss.max_hdop", self.max_hdop)?;
        c.range("gnss.min_satellites", self.min_satellites as f64, 0.0, 64.0)?;
        c.range("gnss.silence_s", self.silence_s, 0.2, 60.0)?;
        c.range("gnss.degrade_after_s", self.degrade_after_s, 0.0, 10.0)?;
        c.range("gnss.recover_after_s", self.recover_after_s, 0.0, 3600.0)
    }
}

/// When VISION_POSITION_ESTIMATE goes out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SendMode {
    /// Only while GNSS is degraded.
    Degraded,
    /// All the time (PX4 EKF2 then aligns the estimates to GNSS while GNSS is good; ArduPilot's
    /// VISO_TYPE 1 backend does no such alignment, AP_VisualOdom_MAV.cpp, but its pre-arm
    /// check wants estimates, AP_VisualOdom.cpp `pre_arm_check`).
    Always,
}

/// Which message carries the estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMessage {
    /// VISION_POSITION_ESTIMATE (102): ArduPilot and PX4.
    VisionPositionEstimate,
    /// ODOMETRY (331) in MAV_FRAME_LOCAL_NED with a quality: PX4 only (ArduPilot takes
    /// ODOMETRY only in LOCAL_FRD / BODY_FRD and drops the rest, GCS_Common.cpp).
    Odometry,
}

/// `[sender]`: VISION_POSITION_ESTIMATE policy, EKF source switching, origin setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SenderSettings {
    /// `"degraded"` or `"always"`.
    pub send: SendMode,
    /// `"vision_position_estimate"` or `"odometry"`.
    pub message: OutputMessage,
    /// Most estimates per second.
    pub max_rate_hz: f64,
    /// An estimate older than this (frame capture to now) is not sent, milliseconds.
    pub max_track_age_ms: f64,
    /// Floor of the per-axis position σ put in the covariance, metres.
    pub min_sigma_m: f64,
    /// Variance put on roll, pitch and yaw (a ground camera measures no attitude), rad².
    pub attitude_variance_rad2: f64,
    /// Send MAV_CMD_SET_EKF_SOURCE_SET on GNSS degradation and recovery (ArduPilot).
    pub switch_source_set: bool,
    /// EKF source set (1..3) that uses GNSS.
    pub gnss_source_set: u8,
    /// EKF source set (1..3) that uses ExternalNav (EK3_SRCn_POSXY/POSZ = 6).
    pub vision_source_set: u8,
    /// Wait this long for a COMMAND_ACK before retrying, seconds.
    pub command_timeout_s: f64,
    /// Attempts of a command before giving up.
    pub command_attempts: u32,
    /// With no GPS_GLOBAL_ORIGIN from the autopilot and GNSS degraded, set the origin from
    /// the model's site origin (MAV_CMD_DO_SET_GLOBAL_ORIGIN, else SET_GPS_GLOBAL_ORIGIN).
    pub set_origin_if_missing: bool,
    /// How long the origin must stay missing before it is set, and between attempts, seconds.
    pub origin_retry_s: f64,
}

impl Default for SenderSettings {
    fn default() -> Self {
        SenderSettings {
            send: SendMode::Degraded,
            message: OutputMessage::VisionPositionEstimate,
            max_rate_hz: 30.0,
            max_track_age_ms: 200.0,
            min_sigma_m: 0.1,
            attitude_variance_rad2: 10.0,
            switch_source_set: true,
            gnss_source_set: 1,
            vision_source_set: 2,
            command_timeout_s: 1.0,
            command_attempts: 5,
            set_origin_if_missing: false,
            origin_retry_s: 5.0,
        }
    }
}

impl SenderSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        c.range("sender.max_rate_hz", self.max_rate_hz, 0.5, 200.0)?;
        c.range(
            "sender.max_track_age_ms",
            self.max_track_age_ms,
            1.0,
            5000.0,
        )?;
        c.range("sender.min_sigma_m", self.min_sigma_m, 0.001, 1000.0)?;
        c.range(
            "sender.attitude_variance_rad2",
            self.attitude_variance_rad2,
            0.01,
            1.0e6,
        )?;
        c.range(
            "sender.gnss_source_set",
            self.gnss_source_set as f64,
            1.0,
            3.0,
        )?;
        c.range(
            "sender.vision_source_set",
            self.vision_source_set as f64,
            1.0,
            3.0,
        )?;
        if self.switch_source_set && self.gnss_source_set == self.vision_source_set {
            return Err(c.fail(
                "sender.vision_source_set",
                "must differ from sender.gnss_source_set when switch_source_set = true",
            ));
        }
        c.range(
            "sender.command_timeout_s",
            self.command_timeout_s,
            0.05,
            60.0,
        )?;
        c.range(
            "sender.command_attempts",
            self.command_attempts as f64,
            1.0,
            100.0,
        )?;
        c.range("sender.origin_retry_s", self.origin_retry_s, 0.5, 600.0)
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Settings;

    fn err(toml: &str) -> String {
        Settings::from_toml_str(toml, "s.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn errors_name_the_key() {
        assert!(err("[link]\nurl = \"udpin:x\"\n").contains("key `link.url`: expected HOST:PORT"));
        assert!(err("[link]\nsystem_id = 0\n").contains("key `link.system_id`"));
        assert!(err("[link]\nsystem_id = \"me\"\n").contains("link.system_id"));
        assert!(err("[link]\ncomponent_id = 300\n").contains("link.component_id"));
        assert!(err("[gnss]\nmin_fix_type = 7\n").contains("key `gnss.min_fix_type`"));
        assert!(err("[gnss]\nreceivers = \"both\"\n").contains("gnss.receivers"));
        assert!(err("[sender]\nsend = \"sometimes\"\n").contains("sender.send"));
        assert!(
            err("[sender]\nswitch_source_set = true\nvision_source_set = 1\n")
                .contains("key `sender.vision_source_set`")
        );
        assert!(err("[sender]\nmax_rate_hz = 0\n").contains("sender.max_rate_hz"));
    }

    #[test]
    fn explicit_values_parse() {
        let s = Settings::from_toml_str(
            "[link]\nsystem_id = 42\ntarget_system = 1\nurl = \"serial:/dev/ttyAMA0:921600\"\n\
             [sender]\nsend = \"always\"\n[gnss]\nreceivers = \"primary\"\n",
            "s.toml",
        )
        .unwrap();
        assert_eq!(s.link.system_id, crate::check::AutoOr::Value(42));
        assert_eq!(s.sender.send, super::SendMode::Always);
        assert_eq!(s.gnss.receivers, super::ReceiverRule::Primary);
    }
}
