"""Protobuf stubs generated from ``protocol/proto`` on first use.

The ``.proto`` files of the repository are the single definition of the
wire format; the Python stubs are generated from them with grpcio-tools'
bundled ``protoc`` into ``_gen/`` next to this file (not committed), and
regenerated whenever a ``.proto`` file is newer than the stubs.
"""

import os
import pathlib
import shutil
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
GEN = HERE / "_gen"


def proto_root() -> pathlib.Path:
    """The repository's ``protocol/proto`` folder (or ``$MINELOOP_PROTO_DIR``)."""
    env = os.environ.get("MINELOOP_PROTO_DIR")
    root = pathlib.Path(env) if env else HERE.parent.parent / "protocol" / "proto"
    if not root.is_dir():
        raise FileNotFoundError(
            f"MineLoop .proto files not found at {root}; set MINELOOP_PROTO_DIR to protocol/proto"
        )
    return root


def _stale(root: pathlib.Path) -> bool:
    stamp = GEN / ".stamp"
    if not stamp.exists():
        return True
    built = stamp.stat().st_mtime
    return any(p.stat().st_mtime > built for p in root.rglob("*.proto"))


def generate() -> None:
    """(Re)generates the stubs; safe when several processes race."""
    from grpc_tools import protoc
    import grpc_tools

    root = proto_root()
    if not _stale(root):
        return
    well_known = pathlib.Path(grpc_tools.__file__).parent / "_proto"
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*.proto"))
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="_gen.", dir=HERE))
    code = protoc.main(["protoc", f"-I{root}", f"-I{well_known}", f"--python_out={tmp}", *files])
    if code != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"protoc failed ({code}) on {root}")
    (tmp / ".stamp").write_text("generated from protocol/proto\n")
    old = HERE / f"_gen.old.{os.getpid()}"
    if GEN.exists():
        try:
            GEN.rename(old)
        except OSError:
            pass
    try:
        tmp.rename(GEN)
    except OSError:
        # Another process won the race; its stubs are as good as ours.
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)


generate()
if str(GEN) not in sys.path:
    sys.path.insert(0, str(GEN))

from mineloop.v1 import episode_pb2 as episode  # noqa: E402
from mineloop.v1 import policy_to_sim_pb2 as policy_to_sim  # noqa: E402
from mineloop.v1 import sim_to_policy_pb2 as sim_to_policy  # noqa: E402

__all__ = ["episode", "policy_to_sim", "sim_to_policy", "generate"]
