//! The recorder's writer thread: everything the service receives is encoded and written here,
//! so that the thread on the iceoryx2 side only copies and hands over.
//!
//! Two queues, both bounded: the views (three 1.8 MB frames, from a pool of buffers; when none
//! is free the frame is dropped and counted) and every other frame (points, actions, commands,
//! verdicts, heartbeats: small, never dropped while the queue has room, counted if it had none).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use foxglove::schemas::{CompressedImage, FrameTransforms, ImageAnnotations, SceneUpdate};
use foxglove::{Channel, ChannelBuilder, Context, WebSocketServerHandle};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH, VIEWS};
use shared_types::{
    ActionFrame, Heartbeat, KeypointFrame, RobotState, SafetyVerdict, ServiceCounters, StereoFrame,
    TargetCommand,
};

use crate::config::{ImageFormat, RecorderConfig};
use crate::file::{Recording, Rotation};
use crate::messages::{
    self, Action, Beat, CameraFrame, Command, Cycle, Robot, VerdictRecord, WallClock,
};
use crate::topics;

/// Every frame but the views, copied as it came.
#[derive(Clone, Copy)]
pub enum Record {
    Keypoints(KeypointFrame),
    Action(ActionFrame),
    Robot(RobotState),
    Command(TargetCommand),
    Verdict(SafetyVerdict),
    Heartbeat(Heartbeat),
}

/// Stereo frames in flight between the two threads.
const IMAGE_BUFFERS: usize = 3;

/// Small frames the writer may be behind by: at 100 Hz robot state, 50 Hz verdicts and six
/// services' 50 Hz heartbeats, about two seconds.
const RECORD_QUEUE: usize = 1024;

/// What the writer did, for the service's heartbeat and its last words.
#[derive(Debug, Default)]
pub struct WriterStatus {
    /// Messages written (every channel).
    pub written: AtomicU64,
    /// Stereo frames not recorded: the writer was behind (no free buffer), or recording stopped.
    pub images_dropped: AtomicU64,
    /// Other frames not recorded: the queue was full, or recording stopped.
    pub records_dropped: AtomicU64,
    /// Recording stopped on a failed write (a full disk): the service goes on, Degraded.
    pub failed: AtomicBool,
    /// Old recordings removed to keep the folder under `max_total_mb`.
    pub files_removed: AtomicU64,
}

impl WriterStatus {
    /// As a heartbeat's counters: handled, messages written; rejected, views not recorded;
    /// late, other frames not recorded (none while the writer keeps up); clamped, old
    /// recordings removed for the folder's cap.
    pub fn counters(&self) -> ServiceCounters {
        ServiceCounters {
            handled: self.written.load(Ordering::Relaxed),
            rejected: self.images_dropped.load(Ordering::Relaxed),
            late: self.records_dropped.load(Ordering::Relaxed),
            clamped: self.files_removed.load(Ordering::Relaxed),
            ..ServiceCounters::default()
        }
    }
}

/// The iceoryx2 side's end: hands frames over without waiting.
pub struct Handoff {
    records: Sender<Record>,
    images: Sender<Box<StereoFrame>>,
    free: Receiver<Box<StereoFrame>>,
    pub status: Arc<WriterStatus>,
}

impl Handoff {
    /// Queues a small frame; a full queue drops it (counted).
    pub fn record(&self, r: Record) {
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = self.records.try_send(r)
        {
            self.status.records_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Copies a stereo frame into a free buffer and queues it; none free drops it (counted).
    pub fn image(&self, frame: &StereoFrame) {
        match self.free.try_recv() {
            Ok(mut buffer) => {
                buffer.header = frame.header;
                for (to, from) in buffer.images.iter_mut().zip(&frame.images) {
                    to.copy_from_slice(from);
                }
                if self.images.try_send(buffer).is_err() {
                    self.status.images_dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(_) => {
                self.status.images_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// A zeroed stereo frame on the heap (1.8 MB: never on a stack).
fn blank_frame() -> Box<StereoFrame> {
    shared_types::zeroed_box()
}

/// The channels of a recording, in the context its sinks (the files, the live view) share.
struct Channels {
    camera_frame: Channel<CameraFrame>,
    images: [Channel<CompressedImage>; VIEWS],
    points_on_view: [Channel<ImageAnnotations>; VIEWS],
    chunk_on_view: [Channel<ImageAnnotations>; VIEWS],
    points: Channel<SceneUpdate>,
    chunk: Channel<SceneUpdate>,
    tf: Channel<FrameTransforms>,
    cycle: Channel<Cycle>,
    action: Channel<Action>,
    robot: Channel<Robot>,
    command: Channel<Command>,
    verdict: Channel<VerdictRecord>,
    heartbeat: Channel<Beat>,
}

impl Channels {
    fn new(ctx: &Arc<Context>) -> Channels {
        fn ch<T: foxglove::Encode>(ctx: &Arc<Context>, topic: String) -> Channel<T> {
            ChannelBuilder::new(topic).context(ctx).build()
        }
        Channels {
            camera_frame: ch(ctx, topics::CAMERA_FRAME.into()),
            images: topics::per_view("image").map(|t| ch(ctx, t)),
            points_on_view: topics::per_view("points").map(|t| ch(ctx, t)),
            chunk_on_view: topics::per_view("chunk").map(|t| ch(ctx, t)),
            points: ch(ctx, "/scene/points".into()),
            chunk: ch(ctx, "/scene/chunk".into()),
            tf: ch(ctx, "/tf".into()),
            cycle: ch(ctx, topics::TRACKER_CYCLE.into()),
            action: ch(ctx, "/policy/action".into()),
            robot: ch(ctx, topics::ROBOT_STATE.into()),
            command: ch(ctx, "/controller/command".into()),
            verdict: ch(ctx, "/watchdog/verdict".into()),
            heartbeat: ch(ctx, "/heartbeat".into()),
        }
    }
}

/// The writer thread and what it needs to end well.
pub struct Writer {
    thread: Option<std::thread::JoinHandle<()>>,
    _live: Option<WebSocketServerHandle>,
}

impl Writer {
    /// Starts writing `<folder>/<prefix>_*.mcap` (and the live view, when configured). The
    /// first file is created before this returns: a folder that cannot be written to is an
    /// error at start.
    pub fn start(cfg: &RecorderConfig, prefix: &str) -> std::io::Result<(Writer, Handoff)> {
        let ctx = Context::new();
        let channels = Channels::new(&ctx);
        let live = if cfg.live.enabled {
            let where_ = format!("live view on {}:{}", cfg.live.host, cfg.live.port);
            // The server on a loopback port of its own; clients reach it through the gate.
            let gate = std::net::TcpListener::bind((cfg.live.host.as_str(), cfg.live.port))
                .map_err(|e| std::io::Error::other(format!("{where_}: {e}")))?;
            let server = foxglove::WebSocketServer::new()
                .name(format!("pointpolicy {prefix}"))
                .bind("127.0.0.1", 0)
                .context(&ctx)
                .start_blocking()
                .map_err(|e| std::io::Error::other(format!("{where_}: {e}")))?;
            crate::live_gate::serve(
                gate,
                server.port(),
                crate::live_gate::Admission {
                    token: cfg.live.token.clone(),
                },
            );
            let loopback = ["127.0.0.1", "localhost", "::1"].contains(&cfg.live.host.as_str());
            if !loopback {
                tracing::warn!(host = %cfg.live.host,
                    "the live view listens beyond the loopback: every client that reaches it sees the robot's data (set [recorder.live] token)");
            }
            tracing::info!(host = %cfg.live.host, port = cfg.live.port, "live view up");
            Some(server)
        } else {
            None
        };
        let recording = Recording::begin(
            &ctx,
            &cfg.folder,
            prefix,
            u64::from(cfg.chunk_kb) * 1024,
            Rotation {
                max_bytes: (cfg.rotate_mb * 1e6) as u64,
                max_age: Duration::from_secs_f64(cfg.rotate_s),
                max_total_bytes: (cfg.max_total_mb * 1e6) as u64,
            },
        )?;
        tracing::info!(file = %recording.path().display(), "recording");

        let (records_tx, records_rx) = bounded(RECORD_QUEUE);
        let (images_tx, images_rx) = bounded(IMAGE_BUFFERS);
        let (free_tx, free_rx) = bounded(IMAGE_BUFFERS);
        for _ in 0..IMAGE_BUFFERS {
            free_tx.send(blank_frame()).expect("pool has room");
        }
        let status = Arc::new(WriterStatus::default());
        status
            .files_removed
            .store(recording.removed(), Ordering::Relaxed);
        let mut state = WriterState {
            channels,
            recording: Some(recording),
            clock: WallClock::now(),
            format: cfg.image_format,
            jpeg_quality: cfg.jpeg_quality as i32,
            calibration: match &cfg.calibration {
                Some(path) => CalibrationState::Pending {
                    path: path.clone(),
                    next_try: Instant::now(),
                    warned: false,
                },
                None => CalibrationState::None,
            },
            status: status.clone(),
            last_cameras_ns: 0,
        };
        let flush = Duration::from_secs_f64(cfg.flush_ms / 1e3);
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || {
                lowest_priority();
                state.run(records_rx, images_rx, free_tx, flush)
            })?;
        Ok((
            Writer {
                thread: Some(thread),
                _live: live,
            },
            Handoff {
                records: records_tx,
                images: images_tx,
                free: free_rx,
                status,
            },
        ))
    }

    /// Waits for the writer to write what is queued and close its file (the handoff dropped).
    pub fn finish(mut self) {
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the writer thread panicked; the file ends at its last chunk");
        }
    }
}

/// The recorder runs only when nothing else wants the CPU (SCHED_IDLE; the threads it starts
/// inherit it), and OpenCV encodes on the writer's thread alone: on the 2-core development VM,
/// recording 60 views a second at SCHED_OTHER took the skeleton pipeline's p99 from 0.6 to
/// 1.4 ms (docs/benchmarks.md).
pub fn lowest_priority() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; SCHED_IDLE takes priority 0.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
        tracing::warn!(error = %std::io::Error::last_os_error(), "the writer keeps its priority");
    }
    if let Err(e) = opencv::core::set_num_threads(1) {
        tracing::warn!(error = %e, "OpenCV may encode on several threads");
    }
}

/// The cameras' calibration, read when first needed and again once a second until it reads
/// (the simulator writes its own as it starts).
enum CalibrationState {
    Pending {
        path: PathBuf,
        next_try: Instant,
        warned: bool,
    },
    Loaded(pp_geometry::calibration::Calibration),
    None,
}

struct WriterState {
    channels: Channels,
    recording: Option<Recording>,
    clock: WallClock,
    format: ImageFormat,
    jpeg_quality: i32,
    calibration: CalibrationState,
    status: Arc<WriterStatus>,
    last_cameras_ns: u64,
}

impl WriterState {
    fn run(
        &mut self,
        records: Receiver<Record>,
        images: Receiver<Box<StereoFrame>>,
        free: Sender<Box<StereoFrame>>,
        flush: Duration,
    ) {
        let mut next_flush = Instant::now() + flush;
        let mut open = true;
        while open {
            // The small frames first: they are never the ones dropped.
            let mut idle = true;
            while let Ok(r) = records.try_recv() {
                self.write_record(&r);
                idle = false;
            }
            if let Ok(frame) = images.try_recv() {
                self.write_image(&frame);
                let _ = free.send(frame);
                idle = false;
            }
            if idle {
                let wait = next_flush.saturating_duration_since(Instant::now());
                crossbeam_channel::select! {
                    recv(records) -> r => match r {
                        Ok(r) => self.write_record(&r),
                        Err(_) => open = false,
                    },
                    recv(images) -> f => if let Ok(frame) = f {
                        self.write_image(&frame);
                        let _ = free.send(frame);
                    },
                    default(wait) => {}
                }
            }
            if Instant::now() >= next_flush {
                next_flush = Instant::now() + flush;
                self.flush();
            }
        }
        // The service is stopping: what is left in the image queue, then the file's summary.
        while let Ok(frame) = images.try_recv() {
            self.write_image(&frame);
        }
        if let Some(mut r) = self.recording.take() {
            match r.close() {
                Ok(()) => {
                    tracing::info!(file = %r.path().display(), bytes = r.bytes(), "recording closed")
                }
                Err(e) => {
                    tracing::error!(file = %r.path().display(), error = %e, "recording ended badly")
                }
            }
        }
    }

    fn recording(&self) -> bool {
        self.recording.is_some()
    }

    fn flush(&mut self) {
        let Some(r) = self.recording.as_mut() else {
            return;
        };
        match r.flush_and_rotate() {
            Ok(Some(closed)) => {
                self.status
                    .files_removed
                    .store(r.removed(), Ordering::Relaxed);
                tracing::info!(closed = %closed.display(), next = %r.path().display(), "recording rotated")
            }
            Ok(None) => {}
            Err(e) => self.fail(e.to_string()),
        }
    }

    /// Stops recording for good: a disk that failed once is not written to again.
    fn fail(&mut self, error: String) {
        if let Some(mut r) = self.recording.take() {
            tracing::error!(file = %r.path().display(), %error,
                "recording stopped: the file ends at its last chunk; the robot goes on");
            r.abandon();
        }
        self.status.failed.store(true, Ordering::Relaxed);
    }

    fn check_written(&mut self, messages: u64) {
        if let Some(e) = self.recording.as_ref().and_then(|r| r.failure()) {
            self.fail(e);
            return;
        }
        self.status.written.fetch_add(messages, Ordering::Relaxed);
    }

    fn calibration(&mut self) -> Option<&pp_geometry::calibration::Calibration> {
        if let CalibrationState::Pending {
            path,
            next_try,
            warned,
        } = &mut self.calibration
            && Instant::now() >= *next_try
        {
            match pp_geometry::calibration::Calibration::load(path) {
                Ok(c) => self.calibration = CalibrationState::Loaded(c),
                Err(e) => {
                    if !*warned {
                        tracing::warn!(error = %e, "no points drawn on the views until it reads");
                        *warned = true;
                    }
                    *next_try = Instant::now() + Duration::from_secs(1);
                }
            }
        }
        match &self.calibration {
            CalibrationState::Loaded(c) => Some(c),
            _ => None,
        }
    }

    fn write_record(&mut self, r: &Record) {
        if !self.recording() {
            self.status.records_dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let clock = self.clock;
        let meta = |mono_ns: u64| foxglove::PartialMetadata::with_log_time(clock.wall_ns(mono_ns));
        let ch = &self.channels;
        let written = match r {
            Record::Keypoints(kp) => {
                let t = kp.stamps.t_tracked_ns;
                ch.cycle.log_with_meta(&Cycle::of(kp), meta(t));
                ch.points
                    .log_with_meta(&messages::points_scene(&clock, kp), meta(t));
                let mut n = 2;
                let cameras_due = t >= self.last_cameras_ns + 1_000_000_000;
                if let Some(cal) = self.calibration() {
                    let views: Vec<_> = (0..VIEWS)
                        .map(|v| messages::points_on_view(&clock, cal, v, kp))
                        .collect();
                    let cameras = cameras_due.then(|| messages::camera_transforms(&clock, t, cal));
                    let ch = &self.channels;
                    for (v, a) in views.iter().enumerate() {
                        ch.points_on_view[v].log_with_meta(a, meta(t));
                    }
                    n += VIEWS as u64;
                    if let Some(tf) = cameras {
                        ch.tf.log_with_meta(&tf, meta(t));
                        self.last_cameras_ns = t;
                        n += 1;
                    }
                }
                n
            }
            Record::Action(a) => {
                let t = a.stamps.t_action_ns;
                ch.action.log_with_meta(&Action::of(a), meta(t));
                ch.chunk
                    .log_with_meta(&messages::chunk_scene(&clock, a), meta(t));
                let mut n = 2;
                if let Some(cal) = self.calibration() {
                    let views: Vec<_> = (0..VIEWS)
                        .map(|v| messages::chunk_on_view(&clock, cal, v, a))
                        .collect();
                    for (v, ann) in views.iter().enumerate() {
                        self.channels.chunk_on_view[v].log_with_meta(ann, meta(t));
                    }
                    n += VIEWS as u64;
                }
                n
            }
            Record::Robot(s) => {
                ch.robot.log_with_meta(&Robot::of(s), meta(s.t_ns));
                ch.tf
                    .log_with_meta(&messages::hand_transform(&clock, s), meta(s.t_ns));
                2
            }
            Record::Command(c) => {
                let t = c.stamps.t_command_ns;
                ch.command.log_with_meta(&Command::of(c), meta(t));
                ch.tf
                    .log_with_meta(&messages::target_transform(&clock, c), meta(t));
                2
            }
            Record::Verdict(v) => {
                ch.verdict
                    .log_with_meta(&VerdictRecord::of(v), meta(v.t_ns));
                1
            }
            Record::Heartbeat(h) => {
                ch.heartbeat.log_with_meta(&Beat::of(h), meta(h.t_ns));
                1
            }
        };
        self.check_written(written);
    }

    /// The frame's header, then its two views: a frame is recorded whole or not at all.
    fn write_image(&mut self, frame: &StereoFrame) {
        if !self.recording() {
            self.status.images_dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let h = &frame.header;
        let camera_names: Vec<String> = match self.calibration() {
            Some(cal) => cal.cameras.iter().map(|c| c.name.clone()).collect(),
            None => topics::VIEW_NAMES.iter().map(|v| (*v).to_owned()).collect(),
        };
        let mut encoded = Vec::with_capacity(VIEWS);
        for v in 0..VIEWS {
            match self.encode(&frame.images[v]) {
                Ok(d) => encoded.push(d),
                Err(e) => {
                    tracing::warn!(view = v, error = %e, "a view could not be encoded");
                    self.status.images_dropped.fetch_add(1, Ordering::Relaxed);
                    return;
                }
            }
        }
        let meta = |t| foxglove::PartialMetadata::with_log_time(self.clock.wall_ns(t));
        self.channels
            .camera_frame
            .log_with_meta(&CameraFrame::of(h), meta(h.stamps.t_capture_ns[0]));
        for (v, data) in encoded.into_iter().enumerate() {
            let t = h.stamps.t_capture_ns[v];
            let name = camera_names
                .get(v)
                .map_or(topics::VIEW_NAMES[v], String::as_str);
            let msg = messages::image(&self.clock, t, name, data, self.format.as_str());
            self.channels.images[v].log_with_meta(&msg, meta(t));
        }
        self.check_written(1 + VIEWS as u64);
    }

    /// One RGB view as JPEG or PNG.
    fn encode(&self, rgb: &[u8]) -> opencv::Result<Vec<u8>> {
        let flat =
            Mat::new_rows_cols_with_data(IMAGE_HEIGHT as i32, (IMAGE_WIDTH * 3) as i32, rgb)?;
        let image = flat.reshape(3, IMAGE_HEIGHT as i32)?;
        let mut bgr = Mat::default();
        opencv::imgproc::cvt_color_def(&image, &mut bgr, opencv::imgproc::COLOR_RGB2BGR)?;
        let mut params = Vector::<i32>::new();
        let ext = match self.format {
            ImageFormat::Jpeg => {
                params.push(opencv::imgcodecs::IMWRITE_JPEG_QUALITY);
                params.push(self.jpeg_quality);
                ".jpg"
            }
            ImageFormat::Png => {
                // The fastest compression: the recorder must keep up at the frame rate.
                params.push(opencv::imgcodecs::IMWRITE_PNG_COMPRESSION);
                params.push(1);
                ".png"
            }
        };
        let mut out = Vector::<u8>::new();
        opencv::imgcodecs::imencode(ext, &bgr, &mut out, &params)?;
        Ok(out.to_vec())
    }
}
