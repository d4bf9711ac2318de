//! Recording a run: what goes on which topic, with which encoding and schema ([`records`]),
//! and the MCAP recorder thread that writes it durably ([`recorder`]).

pub mod recorder;
pub mod records;
