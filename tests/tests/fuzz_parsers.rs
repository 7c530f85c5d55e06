//! The parsers of what users bring, under the mutation fuzzer (`pp_system_tests::fuzz`):
//! configuration (every service's section), calibration (the project's and the reference's
//! exports), annotation, `.npz` and `.npy`. Each returns an error for a bad input and never
//! panics (issue: safety that survives faults, "Fuzzing"). CI runs 20 000 inputs per parser;
//! the long run is `PP_FUZZ_ITERATIONS=1000000 cargo nextest run --release -p pp_system_tests
//! --test fuzz_parsers` (docs/benchmarks.md has its figures).

use std::path::Path;

use pp_geometry::calibration::Calibration;
use pp_runtime::config::ConfigFile;
use pp_system_tests::fuzz::{corpus, fuzz, iterations};

const CI_INPUTS: u64 = 20_000;

/// Every seed is accepted as it is: the corpus is valid, so mutations start from inputs that
/// reach the parsers' deep checks.
fn seeds_parse(seeds: &[Vec<u8>], parse: impl Fn(&[u8]) -> bool) {
    for (i, s) in seeds.iter().enumerate() {
        assert!(parse(s), "seed {i} is not accepted");
    }
}

/// The configuration's deployment and every service's section, each tried whether or not the
/// others failed (each must fail cleanly); the first error, if any.
fn config_check(bytes: &[u8]) -> Result<(), String> {
    let text = std::str::from_utf8(bytes).map_err(|e| e.to_string())?;
    let f = ConfigFile::parse(Path::new("fuzz.toml"), text).map_err(|e| e.to_string())?;
    let results = [
        f.deployment().map(drop),
        f.section::<pp_camera::CameraConfig>("camera").map(drop),
        f.section::<pp_tracker::TrackerConfig>("tracker").map(drop),
        f.section::<pp_policy::PolicyConfig>("policy").map(drop),
        f.section::<pp_safety::EnvelopeConfig>("envelope").map(drop),
        f.section::<pp_controller::ControllerConfig>("controller")
            .map(drop),
        f.section::<pp_franka_bridge::BridgeConfig>("franka-bridge")
            .map(drop),
        f.section::<pp_watchdog::WatchdogConfig>("watchdog")
            .map(drop),
        f.section::<pp_launcher::config::LauncherConfig>("launcher")
            .map(drop),
    ];
    // The simulator's section has required keys: only a simulator deployment has one.
    let has_sim = text
        .parse::<toml::Table>()
        .is_ok_and(|t| t.contains_key("sim"));
    if has_sim {
        f.section::<pp_sim::config::SimConfig>("sim")
            .map_err(|e| e.to_string())?;
    }
    results
        .into_iter()
        .collect::<Result<Vec<()>, _>>()
        .map(drop)
        .map_err(|e| e.to_string())
}

fn config_parses(bytes: &[u8]) -> bool {
    config_check(bytes).is_ok()
}

#[test]
fn configuration_parser_never_panics() {
    let seeds = corpus("config");
    for (i, s) in seeds.iter().enumerate() {
        config_check(s).unwrap_or_else(|e| panic!("seed {i}: {e}"));
    }
    fuzz("config", &seeds, iterations(CI_INPUTS), config_parses);
}

#[test]
fn calibration_parsers_never_panic() {
    let seeds = corpus("calibration");
    let parse = |b: &[u8]| Calibration::parse(Path::new("fuzz.json"), b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("calibration", &seeds, iterations(CI_INPUTS), parse);

    let seeds = corpus("reference_calibration");
    // The format follows the extension: each seed under both.
    let parse = |b: &[u8]| {
        let npz = Calibration::parse_reference(Path::new("fuzz.npz"), b).is_ok();
        let json = Calibration::parse_reference(Path::new("fuzz.json"), b).is_ok();
        npz || json
    };
    seeds_parse(&seeds, parse);
    fuzz(
        "reference_calibration",
        &seeds,
        iterations(CI_INPUTS),
        parse,
    );
}

#[test]
fn annotation_parser_never_panics() {
    let seeds = corpus("annotation");
    // Its images are not beside the corpus: every input ends in an error, some at the last
    // check (the image file), past every field's.
    let at_images = |b: &[u8]| {
        pp_tracker::annotation::Annotation::parse(Path::new("/nonexistent/annotation.json"), b)
            .is_err_and(|e| e.field.ends_with(".image"))
    };
    seeds_parse(&seeds, at_images);
    fuzz("annotation", &seeds, iterations(CI_INPUTS), at_images);
}

#[test]
fn npz_and_npy_readers_never_panic() {
    let seeds = corpus("npz");
    let parse = |b: &[u8]| pp_geometry::npz::read_npz(b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("npz", &seeds, iterations(CI_INPUTS), parse);

    let seeds = corpus("npy");
    let parse = |b: &[u8]| pp_geometry::npz::parse_npy(b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("npy", &seeds, iterations(CI_INPUTS), parse);
}
