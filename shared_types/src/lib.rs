//! The wire contract of the Point Policy runtime.
//!
//! Every frame that crosses a process boundary is defined here, once: `#[repr(C)]`, fixed size,
//! no pointers, [`ZeroCopySend`](iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend)
//! with an explicit iceoryx2 type name that carries the frame's layout version, so that two
//! processes built from different layouts refuse to connect instead of misreading each other.
//!
//! Units: metres, radians, seconds. Stamps: `CLOCK_MONOTONIC` nanoseconds ([`MonoNs`]).
//! Poses: position + unit quaternion in `[x, y, z, w]` order (nalgebra's storage order).

pub mod frames;
pub mod layout;
pub mod method;
pub mod names;

pub use frames::*;
pub use names::{DeploymentName, ServiceId};
