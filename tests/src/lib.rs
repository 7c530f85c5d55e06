//! Multi-process tests of the runtime live in `tests/`; the misbehaving node they start is the
//! `pp-fault-node` binary beside this file; the parsers' fuzzer is [`fuzz`].

pub mod fuzz;
