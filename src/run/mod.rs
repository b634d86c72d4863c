//! Running a built scene: the `Session` (world, stepper, collider, fluid
//! coupling, probes), the output `Frame` (the only place that knows the wire
//! bytes), the `FrameSink` trait, and the flow slice shown beside the cloth.

pub mod collision_report;
pub mod flow_slice;
pub mod frame;
pub mod headless;
pub mod session;
pub mod sink;
