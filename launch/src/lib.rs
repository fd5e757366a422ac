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

/// A free TCP port on 127.0.0.1 (bound, then released).
pub fn free_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}
