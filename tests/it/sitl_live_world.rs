//! The live world against the simulated autopilot on UDP loopback: the bridge's own link asks
//! for SIM_STATE, the I/O edge decodes it, and the live camera draws the drone where each
//! SIM_STATE says. Every frame is checked against the autopilot's truth at the instant that
//! SIM_STATE was due (found in the peer's log by sequence number and content).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::common::{wait_state, within};
use groundcam::clock::SystemClock;
use groundcam::link::apm::MavMessage;
use groundcam::link::{AutopilotLink, LinkOptions, LinkState, LinkUrl, MavLink};
use groundcam::sitl::autopilot::sim_state::SimStateTruth;
use groundcam::sitl::autopilot::SimAutopilot;
use groundcam::sitl::live_world::{
    feed_sim_state, request_sim_state, LiveWorld, LiveWorldSource, TruthSlot,
};
use groundcam::sitl::peer::{Direction, PeerOptions, SitlPeer};
use groundcam::sitl::scenario::Scenario;
use groundcam::sitl::world::World;
use groundcam::vision::source::FrameSource;

/// Frames taken: 3 s at the scenario camera's 25 Hz.
const FRAMES: usize = 75;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_camera_draws_the_drone_where_the_autopilots_sim_state_puts_it() {
    let s = Scenario::embedded("short").unwrap();
    let world = Arc::new(World::new(&s).unwrap());
    let clock = SystemClock::shared();
    let link = MavLink::open(
        LinkOptions::new(LinkUrl::parse("udpin:127.0.0.1:0").unwrap()),
        clock.clone(),
    );
    wait_state(&link, 5.0, |st| st == LinkState::Listening).await;
    let addr = link.local_addr().unwrap();
    let slot = Arc::new(TruthSlot::default());
    let feed = tokio::spawn(feed_sim_state(link.subscribe(), slot.clone(), Some(1)));
    let peer = SitlPeer::start(
        SimAutopilot::from_scenario(&s).unwrap(),
        clock.clone(),
        PeerOptions::new(LinkUrl::parse(&format!("udpout:{addr}")).unwrap()),
    )
    .await
    .unwrap();
    // A udpin link answers whoever spoke. It counts a frame before it stores the sender's
    // address, so the first frame is not enough: wait for the link to be up (set once the
    // reply address is).
    wait_state(&link, 5.0, |st| st == LinkState::Up).await;
    assert_eq!(slot.counts(), (0, 0), "no SIM_STATE before it is asked for");
    within(
        5.0,
        "SIM_STATE's ACK",
        request_sim_state(&link, (1, 1), 20_000, Duration::from_millis(500)),
    )
    .await
    .expect("the vehicle accepts the interval");

    let log = Arc::new(Mutex::new(Vec::new()));
    let mut camera = LiveWorldSource::new(
        LiveWorld::at_scenario_site(world.clone()),
        slot.clone(),
        clock.clone(),
        Duration::from_secs(5),
        log.clone(),
    );
    let frames = within(
        30.0,
        "the live frames",
        tokio::task::spawn_blocking(move || {
            (0..FRAMES)
                .map(|_| camera.next_frame().unwrap().expect("a frame").t_us)
                .collect::<Vec<i64>>()
        }),
    )
    .await
    .unwrap();
    let report = peer.stop().await.unwrap();
    feed.abort();

    // On the camera's 40 ms grid (a slot missed while busy is dropped, never re-stamped).
    assert!(
        frames
            .windows(2)
            .all(|w| w[1] > w[0] && (w[1] - w[0]) % 40_000 == 0),
        "{frames:?}"
    );
    let sent: Vec<_> = report
        .frames
        .iter()
        .filter(|f| f.direction == Direction::Sent)
        .filter_map(|f| match &f.message {
            MavMessage::SIM_STATE(m) => Some((f, SimStateTruth::from_sim_state(m))),
            _ => None,
        })
        .collect();
    let trajectory = s.trajectory();
    let mut offline = world.renderer();
    let mut buf = vec![0u8; world.camera.width as usize * world.camera.height as usize];
    let log = log.lock().unwrap();
    assert_eq!(log.len(), FRAMES);
    let (mut drawn, mut worst_proj, mut worst_render) = (0, 0.0f64, 0.0f64);
    let mut seen = Vec::new();
    for f in log.iter() {
        // The truth shown arrived before the exposure, and is at most 100 ms old.
        let age = f.t_us - f.truth.received_us as i64;
        assert!(
            (0..100_000).contains(&age),
            "frame at {}: truth {age} µs old",
            f.t_us
        );
        let (frame, _) = sent
            .iter()
            .find(|(p, t)| p.header.sequence == f.truth.sequence && *t == f.truth.truth)
            .expect("the SIM_STATE shown is one the vehicle sent");
        let due_s = frame.due_us.unwrap() as f64 * 1e-6;
        let truth = trajectory.sample(due_s);
        let Some((u, v)) = f.drone_px else {
            continue;
        };
        drawn += 1;
        seen.push((u, v));
        // Metres across the line of sight, so that the bounds hold at any range.
        let p = world.camera.project(&truth.position_ned_m).unwrap();
        let m_per_px = p.depth / world.camera.fx();
        worst_proj = worst_proj.max((p.u - u).hypot(p.v - v) * m_per_px);
        // The scenario's own renderer with the drone at the truth of that instant.
        let exp = world.render(&mut offline, due_s, &mut buf);
        let d = exp.drone.expect("drawn offline too");
        worst_render = worst_render.max((d.u - u).hypot(d.v - v) * m_per_px);
    }
    assert!(
        drawn >= FRAMES * 9 / 10,
        "drone drawn in {drawn} of {FRAMES} frames"
    );
    eprintln!("worst: {worst_proj:.4} m from the projection, {worst_render:.4} m from offline");
    // The silhouette's centroid is not its centre's projection (the landing gear hangs below
    // the body): 6.4 cm at worst in the run this bound was set from.
    assert!(
        worst_proj < 0.1,
        "centroid {worst_proj} m from the truth's projection"
    );
    // SIM_STATE carries degE7 and centimetres (ArduPilot's grid): within 2 cm.
    assert!(
        worst_render < 0.02,
        "{worst_render} m from the offline rendering"
    );
    // The vehicle flew while it was filmed, and the picture followed it.
    let (u0, v0) = seen[0];
    let moved = seen
        .iter()
        .map(|(u, v)| (u - u0).hypot(v - v0))
        .fold(0.0, f64::max);
    eprintln!("the drone moved {moved:.1} px across the frames");
    assert!(moved > 50.0, "the drone moved {moved} px");
    let distinct = {
        let mut q: Vec<u8> = log.iter().map(|f| f.truth.sequence).collect();
        q.dedup();
        q.len()
    };
    assert!(
        distinct >= FRAMES * 9 / 10,
        "{distinct} different SIM_STATE shown"
    );
}
