//! `groundcam fly-sitl`: the operator's mission against an external simulated vehicle.
//!
//! Named apart from `sim` on purpose: `sim` simulates everything itself and commands
//! nothing, `fly-sitl` *flies a vehicle* (arms it, takes off, lands). It flies only simulated
//! ones: it needs the vehicle's SIM_STATE truth to render the camera and refuses to start
//! without it, so it cannot arm a real aircraft by mistake.
//!
//! The mission is the pure [`crate::mission::Mission`]; this edge runs it at 10 Hz on the
//! mission's link (ArduPilot SITL SERIAL0), renders the ground camera from SIM_STATE as it
//! arrives ([`crate::sitl::live_world::LiveWorldSource`]; the site is placed so that the
//! scenario's start point is SITL's home), records the collection session and trains on it
//! with `train`'s code path, then runs the real bridge (`run_bridge`, unchanged) on a second
//! link (SERIAL1) from the approach start to the landing. The score is taken from SIM_STATE
//! ([`crate::mission::score`]). Outputs in `--out`: `collect/` (the session), `model.json`,
//! `mission.tlog` (everything received on the mission's link), `mission.json`.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::app::fly_sitl_io::{self as io, SessionRecorder};
use crate::app::fly_sitl_report::{print_report, FlyReport};
use crate::bridge::run::{run_bridge, BridgeOptions, BridgeReport};
use crate::bridge::vision_thread::{SourceFactory, VisionEvent};
use crate::cli::FlySitlArgs;
use crate::clock::{SharedClock, SystemClock};
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::geo::{Geodetic, LocalNed};
use crate::link::apm::{MavCmd, MavMessage};
use crate::link::{AutopilotLink, Inbox, LinkOptions, LinkUrl, MavLink};
use crate::mission::{
    score_mission, Command, Input, Mission, MissionConfig, MissionEvent, MissionPlan, Recording,
    Telemetry,
};
use crate::regress::settings::SplitKind;
use crate::regress::RegressorKind;
use crate::sitl::autopilot::sim_state::SimStateTruth;
use crate::sitl::live_world::{
    feed_sim_state, request_sim_state, LiveWorld, LiveWorldSource, TruthSlot,
};
use crate::sitl::world::World;
use crate::telemetry::TlogWriter;
use crate::vision::FrameSource;
use crate::workflow::io::connect;
use crate::workflow::model::{estimator_for, site_point};

/// Everything the loop holds.
struct Ctx {
    link: MavLink,
    link_name: String,
    inbox: Inbox,
    target: (u8, u8),
    clock: SharedClock,
    start_us: u64,
    site: LocalNed,
    site_origin: Geodetic,
    world: Arc<World>,
    slot: Arc<TruthSlot>,
    mission: Mission,
    tel: Telemetry,
    rec: Recording,
    tlog: TlogWriter<std::fs::File>,
    recorder: Option<SessionRecorder>,
    training: Option<tokio::task::JoinHandle<std::result::Result<String, String>>>,
    settings: Settings,
    out: PathBuf,
    model: PathBuf,
    bridge_requested: bool,
    deadline_s: f64,
    interrupted: bool,
    collected: (u64, u64),
}

impl Ctx {
    fn t_s(&self, t_us: u64) -> f64 {
        (t_us as f64 - self.start_us as f64) * 1e-6
    }

    /// A camera over the live world (the collection's and the bridge's).
    fn camera(&self) -> SourceFactory {
        let (world, origin) = (self.world.clone(), self.site_origin);
        let (slot, clock) = (self.slot.clone(), self.clock.clone());
        Box::new(move || {
            let src = LiveWorldSource::new(
                LiveWorld::new(world, origin),
                slot,
                clock,
                Duration::from_secs(2),
                Arc::new(Mutex::new(Vec::new())),
            );
            Ok(Box::new(src) as Box<dyn FrameSource>)
        })
    }

    async fn send(&self, m: &MavMessage) -> Result<()> {
        self.link
            .send(m)
            .await
            .map(|_| ())
            .map_err(|e| Error::Runtime(format!("mission link: {e}")))
    }

    async fn execute(&mut self, cmd: Command) -> Result<()> {
        if let Some(m) = io::message_for(&cmd, self.target, &self.site) {
            return self.send(&m).await;
        }
        match cmd {
            Command::StartRecording => {
                let dir = self.out.join("collect");
                let r =
                    SessionRecorder::start(&dir, &self.settings, self.camera(), &self.link_name)?;
                self.recorder = Some(r);
            }
            Command::StopRecording => {
                if let Some(r) = self.recorder.take() {
                    self.collected = r.finish().await?;
                    eprintln!(
                        "fly-sitl: collection recorded, {} frames ({} tracked)",
                        self.collected.0, self.collected.1
                    );
                }
            }
            Command::Train => {
                let (dir, model) = (self.out.join("collect"), self.model.clone());
                let settings = self.settings.clone();
                self.training = Some(tokio::task::spawn_blocking(move || {
                    train(&dir, &model, &settings).map_err(|e| e.to_string())
                }));
            }
            Command::StartBridge => self.bridge_requested = true,
            _ => {}
        }
        Ok(())
    }
}

/// `train --session DIR` with the `best` regressor and the time-blocked split; the training
/// report comes back as text.
fn train(session: &Path, model: &Path, settings: &Settings) -> Result<String> {
    let input = crate::workflow::training::session_input(session, None, None, settings)?;
    let mut log = Vec::new();
    crate::workflow::training::train_and_save(
        &input,
        RegressorKind::Best,
        SplitKind::Blocked,
        settings,
        model,
        &mut log,
    )?;
    Ok(String::from_utf8_lossy(&log).into_owned())
}

async fn next_vision(r: &mut Option<SessionRecorder>) -> Option<VisionEvent> {
    match r {
        Some(r) => r.events.recv().await,
        None => std::future::pending().await,
    }
}

async fn next_training(
    h: &mut Option<tokio::task::JoinHandle<std::result::Result<String, String>>>,
) -> std::result::Result<String, String> {
    match h {
        Some(j) => j
            .await
            .unwrap_or_else(|e| Err(format!("training panicked: {e}"))),
        None => std::future::pending().await,
    }
}

/// Run the mission until it ends (or, with `until_bridge`, until it asks for the bridge).
async fn drive(ctx: &mut Ctx, until_bridge: bool) -> Result<()> {
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut heartbeat = tokio::time::interval(Duration::from_secs(1));
    let stopped = crate::app::signals::stopped();
    tokio::pin!(stopped);
    loop {
        if ctx.mission.finished() || (until_bridge && ctx.bridge_requested) {
            return Ok(());
        }
        tokio::select! {
            m = ctx.inbox.recv() => {
                let Some(r) = m else {
                    return Err(Error::Runtime("the mission link closed".into()));
                };
                let t = ctx.t_s(r.t_us);
                io::absorb(&r, t, ctx.target, &ctx.site, &mut ctx.tel, &mut ctx.rec);
                ctx.tlog.write_frame(r.t_us, r.frame.as_bytes())?;
                if let Some(rec) = &mut ctx.recorder {
                    rec.message(&r)?;
                }
            }
            _ = tick.tick() => {
                let now = ctx.t_s(ctx.clock.monotonic_us());
                if now > ctx.deadline_s {
                    ctx.execute(Command::SetMode(crate::mission::machine::MODE_LAND)).await?;
                    return Err(Error::Runtime(format!(
                        "the mission did not finish in {:.0} s (stage {:?}); LAND asked",
                        ctx.deadline_s, ctx.mission.stage()
                    )));
                }
                for c in ctx.mission.step(now, &ctx.tel) {
                    ctx.execute(c).await?;
                }
            }
            _ = heartbeat.tick() => ctx.send(&crate::link::heartbeat::gcs_heartbeat()).await?,
            ev = next_vision(&mut ctx.recorder) => {
                let unix_s = ctx.clock.unix_us() as f64 * 1e-6;
                match (ev, &mut ctx.recorder) {
                    (Some(ev), Some(rec)) => rec.vision(ev, unix_s)?,
                    _ => return Err(Error::Runtime("the collection camera ended".into())),
                }
            }
            r = next_training(&mut ctx.training) => {
                ctx.training = None;
                match &r {
                    Ok(log) => eprint!("{log}"),
                    Err(e) => eprintln!("fly-sitl: training failed: {e}"),
                }
                ctx.mission.input(Input::Trained(r.map(|_| ())));
            }
            _ = &mut stopped => {
                ctx.interrupted = true;
                let _ = ctx.execute(Command::SetMode(crate::mission::machine::MODE_LAND)).await;
                return Ok(());
            }
        }
    }
}

/// Wait for the vehicle's first HEARTBEAT; (system, component).
async fn find_vehicle(inbox: &mut Inbox) -> Result<(u8, u8)> {
    let found = tokio::time::timeout(Duration::from_secs(60), async {
        while let Some(r) = inbox.recv().await {
            if let MavMessage::HEARTBEAT(h) = &r.message {
                if h.autopilot != crate::link::apm::MavAutopilot::MAV_AUTOPILOT_INVALID {
                    return Some((r.header.system_id as u8, r.header.component_id));
                }
            }
        }
        None
    })
    .await;
    match found {
        Ok(Some(t)) => Ok(t),
        _ => Err(Error::Runtime("no autopilot HEARTBEAT in 60 s".into())),
    }
}

/// Fly the whole mission.
async fn fly(
    args: &FlySitlArgs,
    settings: &Settings,
    scenario_name: &str,
    cfg: MissionConfig,
    world: Arc<World>,
    out: &Path,
) -> Result<FlyReport> {
    let clock: SharedClock = Arc::new(SystemClock::new());
    let url = LinkUrl::parse(&args.autopilot)?;
    let mut opts = LinkOptions::new(url);
    opts.system_id = 255;
    opts.component_id = 190;
    let link = MavLink::open(opts, clock.clone());
    let mut inbox = link.subscribe();
    let target = find_vehicle(&mut inbox).await?;
    io::request_streams(&link, target).await?;
    request_sim_state(&link, target, 20_000, Duration::from_secs(2))
        .await
        .map_err(|e| Error::Runtime(format!("{e}: fly-sitl flies simulated vehicles only")))?;
    let slot = Arc::new(TruthSlot::default());
    tokio::spawn(feed_sim_state(
        link.subscribe(),
        slot.clone(),
        Some(target.0),
    ));
    let slot2 = slot.clone();
    let first = tokio::task::spawn_blocking(move || slot2.wait_first(Duration::from_secs(10)))
        .await
        .ok()
        .flatten()
        .ok_or_else(|| {
            Error::Runtime("no SIM_STATE in 10 s: fly-sitl flies simulated vehicles only".into())
        })?;
    // The vehicle stands at SITL's home: the site is placed so that home is the plan's home.
    let home: SimStateTruth = first.truth;
    let site_origin = LiveWorld::site_from_home(home.position, cfg.plan.home);
    eprintln!(
        "fly-sitl: vehicle {}/{} at {:.7}, {:.7}, {:.1} m; site origin {:.7}, {:.7}",
        target.0,
        target.1,
        home.position.lat_deg,
        home.position.lon_deg,
        home.position.alt_m,
        site_origin.lat_deg,
        site_origin.lon_deg
    );
    let start_us = clock.monotonic_us();
    let pad = cfg.plan.pad;
    let mut ctx = Ctx {
        link: link.clone(),
        link_name: args.autopilot.clone(),
        inbox,
        target,
        clock: clock.clone(),
        start_us,
        site: LocalNed::new(site_origin),
        site_origin,
        world,
        slot,
        mission: Mission::new(cfg),
        tel: Telemetry::default(),
        rec: Recording::default(),
        tlog: TlogWriter::create(&out.join("mission.tlog"))?,
        recorder: None,
        training: None,
        settings: settings.clone(),
        out: out.to_path_buf(),
        model: args.model.clone().unwrap_or_else(|| out.join("model.json")),
        bridge_requested: false,
        deadline_s: args.timeout_s,
        interrupted: false,
        collected: (0, 0),
    };
    drive(&mut ctx, true).await?;
    let mut bridge_report = BridgeReport::default();
    if ctx.bridge_requested && !ctx.mission.finished() && !ctx.interrupted {
        eprintln!("fly-sitl: starting the bridge on {}", args.bridge_link);
        let (estimator, file) = estimator_for(&ctx.model, settings)?;
        let (blink, session) = connect(
            LinkUrl::parse(&args.bridge_link)?,
            settings,
            clock.clone(),
            site_point(&file),
        )?;
        let acks = Arc::new(Mutex::new(Vec::new()));
        let (acks2, mut binbox, t0) = (acks.clone(), blink.subscribe(), start_us);
        let watcher = tokio::spawn(async move {
            while let Some(r) = binbox.recv().await {
                if let MavMessage::COMMAND_ACK(a) = &r.message {
                    if a.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET {
                        let t = (r.t_us as f64 - t0 as f64) * 1e-6;
                        acks2
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push((t, format!("{:?}", a.result)));
                    }
                }
            }
        });
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let camera = ctx.camera();
        let bridge = run_bridge(
            settings,
            estimator,
            camera,
            blink,
            &session,
            clock.clone(),
            async {
                let _ = rx.await;
            },
            BridgeOptions {
                status_interval_s: 5.0,
                max_frames: None,
                keep_estimates: false,
            },
        );
        let mission = async {
            let r = drive(&mut ctx, false).await;
            let _ = tx.send(());
            r
        };
        let (b, m) = tokio::join!(bridge, mission);
        watcher.abort();
        m?;
        bridge_report = b?;
        ctx.rec.source_set_acks = acks.lock().unwrap_or_else(|e| e.into_inner()).clone();
        ctx.rec.estimates_sent = bridge_report.sender.sent;
    } else {
        drive(&mut ctx, false).await?;
    }
    ctx.tlog.flush()?;
    let score = score_mission(&ctx.rec, &ctx.mission.times, ctx.mission.events(), pad);
    let plan = &ctx.mission.config().plan;
    let camera = ctx.world.camera.centre;
    Ok(FlyReport {
        scenario: scenario_name.to_string(),
        with_bridge: ctx.mission.config().bridge,
        finished: format!("{:?}", ctx.mission.stage()),
        pad_ned_m: [pad.x, pad.y, pad.z],
        pad_from_camera_m: plan.pad_distance_m(&camera),
        approach_length_m: plan.approach_length_m(),
        home: [plan.home.x, plan.home.y, plan.home.z],
        score,
        collection_frames: ctx.collected.0,
        collection_tracked: ctx.collected.1,
        bridge_frames: bridge_report.frames,
        bridge_tracked: bridge_report.tracked_frames,
        times: ctx.mission.times.into(),
        events: ctx
            .mission
            .events()
            .iter()
            .map(|e: &MissionEvent| (e.t_s, e.what.clone()))
            .collect(),
        interrupted: ctx.interrupted,
    })
}

/// Run `groundcam fly-sitl`.
pub fn run(args: &FlySitlArgs, settings: &Settings) -> anyhow::Result<()> {
    crate::vision::capture::quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let scenario = crate::app::sim::load_scenario(args.scenario.as_deref())?;
    let plan = MissionPlan::from_scenario(&scenario).map_err(|e| Error::Usage(e.to_string()))?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("fly-sitl-out").join(&scenario.name));
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, "create", e))?;
    let mut cfg = MissionConfig::new(plan);
    cfg.bridge = !args.no_bridge;
    cfg.collect = !args.no_bridge && args.model.is_none();
    cfg.settle_s = cfg.settle_s.max(scenario.run.lead_s);
    let world = Arc::new(World::new(&scenario)?);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Error::Runtime(format!("tokio runtime: {e}")))?;
    let report = rt.block_on(fly(args, settings, &scenario.name, cfg, world, &out))?;
    let json = serde_json::to_string_pretty(&report)?;
    let path = out.join("mission.json");
    std::fs::write(&path, json.clone() + "\n").map_err(|e| Error::io(&path, "write", e))?;
    if args.json {
        println!("{json}");
    } else {
        print_report(&report);
    }
    if report.interrupted {
        return Err(Error::Interrupted("fly-sitl interrupted; LAND asked".into()).into());
    }
    Ok(())
}
