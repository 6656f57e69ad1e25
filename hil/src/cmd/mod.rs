//! The commands of `hil`, one module each. Every command returns its exit status; an error is
//! printed by `main` as one line, with status 2 (bad input, nothing done) unless it is a
//! [`Failed`] (the work started and failed: status 1); both are `hil::outcome`'s.

pub mod bench;
pub mod busload;
pub mod campaign;
pub mod compare;
pub mod conformance;
pub mod convert;
pub mod doctor;
pub mod export;
pub mod fmu;
pub mod identify;
pub mod play;
pub mod plot;
pub mod report;
pub mod resim;
pub mod run;
pub mod scenarios;
pub mod tune;

pub use hil::outcome::{exit_status, Failed, INTERRUPTED};
