//! Multi-process tests of the runtime live in `tests/`; the misbehaving node they start is the
//! `pp-fault-node` binary beside this file; the parsers' fuzzer is [`fuzz`]; two hosts on one
//! machine (network namespaces, certificates) are [`netns`].

pub mod fuzz;
pub mod netns;
