use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::*;
use crate::clock::ManualClock;
use crate::link::FakeLink;
use crate::sitl::autopilot::sim_state::sim_state_of;
use crate::sitl::scenario::Scenario;
use crate::sitl::trajectory::TruthSource;

fn world() -> Arc<World> {
    Arc::new(World::new(&Scenario::embedded("short").unwrap()).unwrap())
}

/// The SIM_STATE the simulated autopilot sends for its truth at `t_s`.
fn sim_state_at(w: &World, t_s: f64) -> apm::SIM_STATE_DATA {
    let s = w.trajectory.truth(t_s);
    let site = LocalNed::new(w.scenario.site_origin());
    sim_state_of(&s, &site.geodetic(&s.position_ned_m))
}

fn buffer(w: &World) -> Vec<u8> {
    vec![0; w.camera.width as usize * w.camera.height as usize]
}

#[test]
fn the_drone_is_drawn_where_the_scenario_world_draws_its_truth() {
    let w = world();
    let mut live = LiveWorld::at_scenario_site(w.clone());
    let mut offline = w.renderer();
    let (mut a, mut b) = (buffer(&w), buffer(&w));
    let mut drawn = 0;
    for t in [2.0, 5.0, 9.0, 14.0] {
        let truth = SimStateTruth::from_sim_state(&sim_state_at(&w, t));
        let pose = live.pose(&truth);
        let want = w.pose(t);
        // degE7 and centimetres: the pose read back is within 2 cm of the truth.
        assert!((pose.position - want.position).norm() < 0.02, "t {t}");
        assert!((pose.yaw - want.yaw).abs() < 1e-5, "t {t}");
        let got = live.render(t, Some(&truth), &mut a);
        let exp = w.render(&mut offline, t, &mut b);
        match (got.drone, exp.drone) {
            (Some(g), Some(e)) => {
                // At most the 2 cm of ArduPilot's degE7/centimetre grid, seen from the camera.
                let d = (g.u - e.u).hypot(g.v - e.v);
                let grid_px = w.camera.fx() * 0.02 / e.distance_m;
                assert!(
                    d < grid_px,
                    "t {t}: {d} px from the scenario's own rendering ({grid_px} px allowed)"
                );
                drawn += 1;
            }
            (None, None) => {}
            (g, e) => panic!("t {t}: drawn {} vs {}", g.is_some(), e.is_some()),
        }
    }
    assert!(drawn >= 3, "the drone was in the picture");
}

#[test]
fn no_truth_draws_no_drone() {
    let w = world();
    let mut live = LiveWorld::at_scenario_site(w.clone());
    let mut buf = buffer(&w);
    assert!(live.render(3.0, None, &mut buf).drone.is_none());
}

#[test]
fn a_site_placed_from_home_puts_home_where_the_scenario_starts() {
    let w = world();
    let start = w.trajectory.truth(0.0).position_ned_m;
    let site = LocalNed::new(w.scenario.site_origin());
    let home = site.geodetic(&start);
    let origin = LiveWorld::site_from_home(home, start);
    let back = LocalNed::new(origin).ned(&home);
    assert!((back - start).norm() < 0.005, "{back:?} vs {start:?}");
}

fn timed(w: &World, t_s: f64, received_us: u64) -> TimedTruth {
    TimedTruth {
        received_us,
        sequence: 0,
        truth: SimStateTruth::from_sim_state(&sim_state_at(w, t_s)),
    }
}

#[test]
fn frames_follow_the_camera_grid_and_show_the_latest_truth() {
    let w = world();
    let clock = ManualClock::new(10_000_000, 0);
    let slot = Arc::new(TruthSlot::default());
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut src = LiveWorldSource::new(
        LiveWorld::at_scenario_site(w.clone()),
        slot.clone(),
        Arc::new(clock.clone()),
        Duration::from_secs(1),
        log.clone(),
    );
    slot.put(timed(&w, 3.0, 10_000_000));
    let f0 = src.next_frame().unwrap().unwrap();
    assert_eq!(f0.t_us, 10_000_000);
    slot.put(timed(&w, 3.02, 10_020_000));
    let f1 = src.next_frame().unwrap().unwrap();
    // 25 fps: 40 ms later, the manual clock jumped to it while the source waited.
    assert_eq!(f1.t_us, 10_040_000);
    // 130 ms late: the passed slots 2-4 are dropped, the next one ahead (5) is taken.
    clock.advance_us(130_000);
    let f2 = src.next_frame().unwrap().unwrap();
    assert_eq!(f2.t_us, 10_200_000);
    assert_eq!(f2.index, 5);
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 3);
    assert_eq!(log[1].truth.received_us, 10_020_000);
    assert!(log.iter().all(|f| f.drone_px.is_some()));
    slot.close();
    assert!(src.next_frame().unwrap().is_none());
}

#[test]
fn a_silent_vehicle_is_a_stall_and_a_closed_link_the_end() {
    let w = world();
    let clock: SharedClock = Arc::new(ManualClock::new(1, 0));
    let log = Arc::new(Mutex::new(Vec::new()));
    let slot = Arc::new(TruthSlot::default());
    let mut src = LiveWorldSource::new(
        LiveWorld::at_scenario_site(w.clone()),
        slot.clone(),
        clock.clone(),
        Duration::from_millis(5),
        log.clone(),
    );
    assert!(matches!(src.next_frame(), Err(SourceError::Stalled { .. })));
    // One truth, then nothing: frame 0 shows it, frame 1 (40 ms on) finds it too old.
    slot.put(timed(&w, 3.0, 1));
    assert!(src.next_frame().unwrap().is_some());
    match src.next_frame() {
        Err(SourceError::Stalled { waited_s, .. }) => assert!((waited_s - 0.04).abs() < 1e-6),
        other => panic!("{other:?}"),
    }
    slot.close();
    assert!(src.next_frame().unwrap().is_none());
}

// Multi-threaded: the slot's wait blocks this thread while the edge runs on another.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_edge_keeps_usable_sim_state_of_its_vehicle_and_counts_the_rest() {
    let w = world();
    let clock = ManualClock::new(5_000, 0);
    let (link, peer) = FakeLink::pair(Arc::new(clock.clone()));
    let slot = Arc::new(TruthSlot::default());
    let task = tokio::spawn(feed_sim_state(link.subscribe(), slot.clone(), Some(1)));
    let good = sim_state_at(&w, 4.0);
    let mut zero_q = good.clone();
    (zero_q.q1, zero_q.q2, zero_q.q3, zero_q.q4) = (0.0, 0.0, 0.0, 0.0);
    let mut bad_lat = good.clone();
    (bad_lat.lat_int, bad_lat.lat) = (1_000_000_000, f32::NAN);
    peer.inject(1, 1, &MavMessage::SIM_STATE(zero_q));
    peer.inject(1, 1, &MavMessage::SIM_STATE(bad_lat));
    peer.inject(2, 1, &MavMessage::SIM_STATE(good.clone()));
    peer.inject(1, 1, &MavMessage::SIM_STATE(good.clone()));
    let first = slot.wait_first(Duration::from_secs(5)).expect("a truth");
    assert_eq!(first.received_us, 5_000);
    assert_eq!(first.truth, SimStateTruth::from_sim_state(&good));
    assert_eq!(slot.counts(), (1, 2));
    drop(link);
    drop(peer);
    tokio::time::timeout(Duration::from_secs(5), task)
        .await
        .expect("the edge ends with its link")
        .unwrap();
    assert!(slot.latest().1, "closed");
}

#[tokio::test]
async fn sim_state_is_requested_until_acknowledged() {
    let clock: SharedClock = Arc::new(ManualClock::new(1, 0));
    let (link, mut peer) = FakeLink::pair(clock);
    let ask = {
        let link = link.clone();
        tokio::spawn(async move {
            request_sim_state(&link, (1, 1), 20_000, Duration::from_millis(50)).await
        })
    };
    // The first request goes unanswered; the second is accepted.
    let first = peer.next_sent().await.unwrap();
    let MavMessage::COMMAND_LONG(c) = first.frame.decode().unwrap() else {
        panic!("a COMMAND_LONG")
    };
    assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!((c.param1, c.param2), (108.0, 20_000.0));
    assert_eq!((c.target_system, c.target_component), (1, 1));
    let _second = peer.next_sent().await.unwrap();
    let ack = MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        result: MavResult::MAV_RESULT_ACCEPTED,
        ..Default::default()
    });
    peer.inject(1, 1, &ack);
    assert_eq!(ask.await.unwrap(), Ok(()));
}
