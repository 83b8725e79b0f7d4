//! The SITL edge shared by `sim` and `replay`: a simulated vehicle on a UDP loopback socket,
//! the real bridge (`run_bridge`, unchanged) connected to it like to a flight controller, one
//! clock for both, and what crossed the socket collected at the end.

use std::path::PathBuf;
use std::time::Duration;

use crate::bridge::run::{run_bridge, BridgeOptions, BridgeReport};
use crate::bridge::vision_thread::SourceFactory;
use crate::bridge::Estimator;
use crate::clock::SharedClock;
use crate::config::Settings;
use crate::error::{Error, Result};
use crate::link::{GeoPoint, LinkUrl};
use crate::sitl::peer::{PeerOptions, SitlPeer};
use crate::sitl::vehicle::{ReceivedVision, SimVehicle};

/// The outcome of one bridge flight against a simulated vehicle.
pub struct BridgeFlight<V> {
    /// The vehicle after the flight.
    pub vehicle: V,
    /// Every VISION_POSITION_ESTIMATE the vehicle received (it crossed the socket).
    pub vision: Vec<ReceivedVision>,
    /// Monotonic µs of vehicle time 0 (the camera and the bridge use the same clock).
    pub start_us: u64,
    pub bridge: BridgeReport,
    /// SIGINT or SIGTERM stopped the flight before its camera ended: the scores cover only
    /// part of it.
    pub interrupted: bool,
}

/// How to run it.
pub struct FlightSetup {
    /// Vehicle µs at which the flight starts (the vehicle was already advanced there).
    pub begin_us: u64,
    /// Record both directions into this tlog.
    pub tlog: Option<PathBuf>,
    /// The model's site origin (for the opt-in SET_GPS_GLOBAL_ORIGIN).
    pub site: Option<GeoPoint>,
}

/// Run `vehicle` on a loopback socket and the bridge against it until the camera from
/// `camera(clock, start_us)` ends (or SIGINT/SIGTERM: then [`BridgeFlight::interrupted`]).
/// `start_us` is the monotonic reading of vehicle time 0, so a camera can time its frames on
/// the vehicle's time line; the clock it gets wakes from its sleeps when a stop is requested.
pub fn fly_bridge<V: SimVehicle>(
    vehicle: V,
    settings: &Settings,
    estimator: Estimator,
    clock: SharedClock,
    setup: FlightSetup,
    camera: impl FnOnce(SharedClock, u64) -> SourceFactory,
) -> Result<BridgeFlight<V>> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Error::Runtime(format!("tokio runtime: {e}")))?;
    rt.block_on(async {
        let start_us = clock.monotonic_us().saturating_sub(setup.begin_us);
        let mut opts = PeerOptions::new(LinkUrl::parse("udpin:127.0.0.1:0")?);
        opts.tlog = setup.tlog.clone();
        opts.keep_frames = false;
        opts.start_at_us = Some(start_us);
        let peer = SitlPeer::start(vehicle, clock.clone(), opts).await?;
        let port = peer
            .local_addr()
            .ok_or_else(|| Error::Runtime("simulated vehicle has no socket address".into()))?
            .port();
        let url = LinkUrl::parse(&format!("udpout:127.0.0.1:{port}"))?;
        let (link, session) =
            crate::workflow::io::connect(url, settings, clock.clone(), setup.site)?;
        let interrupted = std::sync::atomic::AtomicBool::new(false);
        let camera_clock = crate::app::signals::InterruptibleClock::shared(clock.clone());
        let bridge = run_bridge(
            settings,
            estimator,
            camera(camera_clock, start_us),
            link,
            &session,
            clock.clone(),
            async {
                crate::app::signals::stopped().await;
                interrupted.store(true, std::sync::atomic::Ordering::SeqCst);
            },
            BridgeOptions {
                status_interval_s: 0.0,
                max_frames: None,
                keep_estimates: true,
            },
        )
        .await?;
        // The last datagrams may still be in flight on loopback: give them up to 2 s.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        while (peer.vision().len() as u64) < bridge.sender.sent
            && tokio::time::Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let report = peer.stop().await?;
        let vision = report.vehicle.record().vision.clone();
        Ok(BridgeFlight {
            vehicle: report.vehicle,
            vision,
            start_us,
            bridge,
            interrupted: interrupted.load(std::sync::atomic::Ordering::SeqCst),
        })
    })
}
