//! The `mineloop` command line: launch files, process supervision, the
//! closed-loop `run`, and the benchmark programs.

pub mod bench;
pub mod export;
pub mod launchfile;
pub mod openloop;
pub mod perf;
pub(crate) mod plot;
pub mod render;
pub mod resim;
pub mod run;

/// A free TCP port on 127.0.0.1 to listen on
/// ([`mineloop_protocol::free_loopback_port`]).
pub fn free_port() -> std::io::Result<u16> {
    mineloop_protocol::free_loopback_port()
}
