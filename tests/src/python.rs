//! The Python client's virtual environment, made on first use: the test
//! command alone sets up what the Python tests need on a fresh machine.

use std::path::PathBuf;
use std::process::Command;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .expect("workspace root")
}

fn run(cmd: &mut Command, what: &str) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The venv's `python`, with `python/requirements.txt` installed. Made under
/// `target/py-venv`, reinstalled when the requirements change; a file lock
/// serialises tests that race to make it.
pub fn python() -> PathBuf {
    venv_python("py-venv", "python/requirements.txt")
}

/// A `python` with the nuScenes devkit (`python/requirements-nuscenes.txt`),
/// in its own venv (`target/nuscenes-venv`): the devkit pins its own numpy.
pub fn nuscenes_python() -> PathBuf {
    venv_python("nuscenes-venv", "python/requirements-nuscenes.txt")
}

fn venv_python(name: &str, requirements: &str) -> PathBuf {
    let target = crate::bin_dir()
        .parent()
        .map(PathBuf::from)
        .expect("target dir");
    let venv = target.join(name);
    let lock = std::fs::File::create(target.join(format!("{name}.lock"))).expect("lock file");
    // SAFETY: flock(2) on a file descriptor we own; released when `lock` drops.
    let rc = unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&lock), libc::LOCK_EX) };
    assert_eq!(rc, 0, "flock py-venv.lock");
    let req = repo_root().join(requirements);
    let wanted = std::fs::read_to_string(&req).expect(requirements);
    let stamp = venv.join(".mineloop-requirements");
    let py = venv.join("bin/python");
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) || !py.exists() {
        if !py.exists() {
            run(
                Command::new("python3").arg("-m").arg("venv").arg(&venv),
                "python3 -m venv",
            );
        }
        run(
            Command::new(&py)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--disable-pip-version-check",
                    "-q",
                    "-r",
                ])
                .arg(&req),
            &format!("pip install -r {requirements}"),
        );
        std::fs::write(&stamp, &wanted).expect("write stamp");
    }
    drop(lock);
    py
}
