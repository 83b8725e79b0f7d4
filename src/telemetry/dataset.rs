//! Labelled datasets: tracked frames (features CSV rows) + labels from telemetry.

use crate::features::{FeatureRow, FeatureTable};
use crate::regress::Observation;
use crate::telemetry::attitude::AttitudeTrack;
use crate::telemetry::labels::{FrameLabelStats, LabelTrack};

/// Label every row of `features` whose capture time `t` (s) plus `offset_s` (log time −
/// feature time) falls where `track` has a label; rows without a label are left out and
/// counted. Existing labels in `features` are replaced. With an `attitude` track, each row
/// also gets the vehicle's attitude at that time (none where the track has no sample).
pub fn label_features(
    features: &FeatureTable,
    track: &LabelTrack,
    attitude: Option<&AttitudeTrack>,
    offset_s: f64,
) -> (FeatureTable, FrameLabelStats) {
    let times: Vec<i64> = features
        .rows
        .iter()
        .map(|r| ((r.t + offset_s) * 1e6).round() as i64)
        .collect();
    let (labels, stats) = track.label_frames(&times);
    let rows: Vec<FeatureRow> = features
        .rows
        .iter()
        .zip(labels)
        .zip(&times)
        .filter_map(|((r, l), &t_us)| {
            l.map(|ned| FeatureRow {
                ned: Some(ned),
                obs: Observation {
                    att: attitude.and_then(|a| a.at(t_us)),
                    ..r.obs
                },
                ..*r
            })
        })
        .collect();
    (
        FeatureTable {
            rows,
            has_bbox: features.has_bbox,
            labelled: true,
        },
        stats,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::GeoOrigin;
    use crate::telemetry::labels::Label;
    use nalgebra::Vector3;

    #[test]
    fn labels_rows_at_their_time_plus_offset_and_drops_the_rest() {
        let track = LabelTrack::new(
            GeoOrigin::new(47.0, 8.0, 400.0),
            (0..11)
                .map(|i| Label {
                    t_us: 1_000_000_000 + i * 100_000,
                    ned: Vector3::new(i as f64, 0.0, -10.0),
                })
                .collect(),
            500_000,
        );
        let row = |t: f64| FeatureRow {
            t,
            frame: 0,
            obs: Observation {
                u: 1.0,
                v: 2.0,
                area: 3.0,
                w: None,
                h: None,
                att: None,
            },
            track: Some(1),
            ned: None,
        };
        let table = FeatureTable {
            rows: vec![row(0.05), row(0.5), row(2.0)],
            has_bbox: false,
            labelled: false,
        };
        let (out, stats) = label_features(&table, &track, None, 1000.0);
        assert_eq!((stats.frames, stats.labelled, stats.unlabelled), (3, 2, 1));
        assert!((out.rows[0].ned.unwrap().x - 0.5).abs() < 1e-9);
        assert!((out.rows[1].ned.unwrap().x - 5.0).abs() < 1e-9);
        assert!(out.labelled);
    }
}
