//! The MuJoCo simulator of the Point Policy runtime (DESIGN 8): a table with the paper's three
//! tasks, a Franka Hand that follows end-effector targets under the FR3's Cartesian limits, two
//! calibrated cameras, and scripted human demonstrations.

pub mod board;
pub mod cameras;
pub mod charuco;
pub mod config;
pub mod correspondence;
pub mod demo;
pub mod episode;
pub mod failure_frame;
pub mod human;
pub mod motion;
pub mod scene;
pub mod script;
pub mod service;
pub mod tasks;
pub mod textures;
pub mod world;
