"""Finds the protobuf module generated from proto/biped/v1/biped.proto.

Looked for, in order: the folder in $BIPED_PROTO_PY (the build writes it to
<build>/clients/python-gen), an earlier import, and the git-ignored folder
biped_client/gen/ (created here with `protoc --python_out` when protoc is on PATH).
"""
import importlib
import os
import pathlib
import shutil
import subprocess
import sys

_HERE = pathlib.Path(__file__).resolve().parent
_REPO_PROTO = _HERE.parents[2] / "proto"
_GEN = _HERE / "gen"


def _load():
    extra = os.environ.get("BIPED_PROTO_PY")
    if extra and extra not in sys.path:
        sys.path.insert(0, extra)
    try:
        return importlib.import_module("biped.v1.biped_pb2")
    except ImportError:
        pass
    if not (_GEN / "biped" / "v1" / "biped_pb2.py").exists():
        protoc = shutil.which("protoc")
        proto = _REPO_PROTO / "biped" / "v1" / "biped.proto"
        if protoc is None or not proto.exists():
            raise ImportError(
                "biped_pb2 not found: build the project (it writes <build>/clients/python-gen) and "
                "set BIPED_PROTO_PY to that folder, or put protoc on PATH")
        _GEN.mkdir(exist_ok=True)
        subprocess.run([protoc, f"--python_out={_GEN}", f"-I{_REPO_PROTO}", str(proto)], check=True)
    sys.path.insert(0, str(_GEN))
    return importlib.import_module("biped.v1.biped_pb2")


pb = _load()
