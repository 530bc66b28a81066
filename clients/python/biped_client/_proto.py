"""Finds the protobuf module generated from proto/biped/v1/biped.proto.

Looked for, in order: an earlier import, the folder in $BIPED_PROTO_PY (the build writes it to
<build>/clients/python-gen), and the git-ignored folder biped_client/gen/ (created here with
`protoc --python_out` when protoc is on PATH).

The module is loaded from its file as biped_client.biped_pb2, not imported as
biped.v1.biped_pb2: the name `biped` belongs to the in-process core (clients/python/biped), which
may stand on sys.path beside this package.
"""
import importlib.util
import os
import pathlib
import shutil
import subprocess
import sys

_HERE = pathlib.Path(__file__).resolve().parent
_REPO_PROTO = _HERE.parents[2] / "proto"
_GEN = _HERE / "gen"
_NAME = "biped_client.biped_pb2"


def _from_file(path):
    spec = importlib.util.spec_from_file_location(_NAME, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[_NAME] = module
    spec.loader.exec_module(module)
    return module


def _load():
    for name in (_NAME, "biped.v1.biped_pb2"):
        if name in sys.modules:
            return sys.modules[name]
    extra = os.environ.get("BIPED_PROTO_PY")
    if extra and (pathlib.Path(extra) / "biped" / "v1" / "biped_pb2.py").exists():
        return _from_file(pathlib.Path(extra) / "biped" / "v1" / "biped_pb2.py")
    generated = _GEN / "biped" / "v1" / "biped_pb2.py"
    if not generated.exists():
        protoc = shutil.which("protoc")
        proto = _REPO_PROTO / "biped" / "v1" / "biped.proto"
        if protoc is None or not proto.exists():
            raise ImportError(
                "biped_pb2 not found: build the project (it writes <build>/clients/python-gen) and "
                "set BIPED_PROTO_PY to that folder, or put protoc on PATH")
        _GEN.mkdir(exist_ok=True)
        subprocess.run([protoc, f"--python_out={_GEN}", f"-I{_REPO_PROTO}", str(proto)], check=True)
    return _from_file(generated)


pb = _load()
