//! Runs of the closed loop: as two processes on a bus ([`runner`], `hil run`), or in one
//! thread with the two nodes handing each other their frames ([`sim`], campaigns and tuning);
//! what they run is a scenario ([`scenario`]).

pub mod runner;
pub mod scenario;
pub mod sim;
