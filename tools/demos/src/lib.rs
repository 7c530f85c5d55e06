//! Demonstration processing (the paper's data pipeline, DESIGN 6 and 10): a task's recorded
//! human demonstrations, two videos each, become the dataset the policy trains on.
//!
//! Per demonstration: the person's hand landmarks in each view ([`hands`], a recorded file or
//! MediaPipe Hands run with ort), triangulated and turned into the robot they stand for
//! (`pp_geometry::human`); the object points followed by the tracker's own library from the
//! task's annotation, the person's hand as the known occluder ([`process`]); subsampled to the
//! control rate; all demonstrations of the task in one NPZ file ([`dataset`]), which
//! [`inspect`] summarises and plots.

#![forbid(unsafe_code)]

pub mod dataset;
pub mod error;
pub mod hands;
pub mod input;
pub mod inspect;
pub mod process;
pub mod truth;
pub mod video;

pub use error::DemoError;
