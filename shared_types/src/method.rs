//! Constants of the Point Policy method (Haldar & Pinto 2025; DESIGN section 6) that fix the
//! sizes of the frames.

/// Robot key points rigidly attached to the gripper (DESIGN 6: point 0 + 8 gripper points).
pub const ROBOT_POINTS: usize = 9;

/// Most object key points a task may use. The reference uses 6-8 (at most 10, so that the
/// policy sees at most 20 tokens); 16 leaves room for the tracker to carry spares.
pub const MAX_OBJECT_POINTS: usize = 16;

/// Observation history length of the policy, in control cycles (DESIGN 6).
pub const HISTORY_LEN: usize = 10;

/// Action chunk length predicted per cycle, in control cycles (DESIGN 6).
pub const CHUNK_LEN: usize = 20;

/// Image width of one camera view, pixels (RealSense D435 colour stream at 640x480).
pub const IMAGE_WIDTH: usize = 640;

/// Image height of one camera view, pixels.
pub const IMAGE_HEIGHT: usize = 480;

/// Bytes per pixel: RGB8.
pub const IMAGE_CHANNELS: usize = 3;

/// Bytes of one RGB8 view.
pub const IMAGE_BYTES: usize = IMAGE_WIDTH * IMAGE_HEIGHT * IMAGE_CHANNELS;

/// Camera views per stereo frame.
pub const VIEWS: usize = 2;

/// Default control cycle: 6 Hz (DESIGN 4).
pub const CONTROL_RATE_HZ: f64 = 6.0;
