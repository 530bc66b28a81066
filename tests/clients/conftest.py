"""Fixtures for the client tests: a real biped-server on a loopback port (the binary CMake
built), the bipedctl and biped-sim binaries, and a port where nothing listens."""
import os
import pathlib
import socket
import subprocess
import sys
import tempfile
import time

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "clients" / "python"))


def _binary(var):
    path = os.environ.get(var)
    if not path or not os.path.exists(path):
        pytest.exit(f"{var} must name the built binary (ctest sets it)", returncode=2)
    return path


@pytest.fixture(scope="session")
def bins():
    return {
        "server": _binary("BIPED_SERVER"),
        "bipedctl": _binary("BIPEDCTL"),
        "sim": _binary("BIPED_SIM"),
    }


class Server:
    def __init__(self, binary, *extra):
        self.dir = tempfile.TemporaryDirectory(prefix="biped-clients-")
        port_file = pathlib.Path(self.dir.name) / "port"
        self.log = open(pathlib.Path(self.dir.name) / "server.log", "w")
        self.proc = subprocess.Popen(
            [binary, "--port", "0", "--port-file", str(port_file), "--web-root", str(REPO / "web"),
             "--workers", "2", "--log-level", "warn", *extra],
            stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.time() + 20
        while not port_file.exists():
            if self.proc.poll() is not None or time.time() > deadline:
                raise RuntimeError("biped-server did not start: " + open(self.log.name).read())
            time.sleep(0.02)
        self.port = int(port_file.read_text().strip())
        self.url = f"ws://127.0.0.1:{self.port}/ws"

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        self.dir.cleanup()


@pytest.fixture(scope="session")
def server(bins):
    s = Server(bins["server"])
    yield s
    s.stop()


@pytest.fixture(scope="session")
def down_url():
    """A loopback port with nothing listening."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return f"ws://127.0.0.1:{port}/ws"


def sim_sweep(bins, spec_path, *extra):
    """The table of `biped-sim sweep` for a sweep file, as bytes."""
    out = subprocess.run([bins["sim"], "sweep", str(spec_path), "--quiet", *extra],
                         capture_output=True, check=True)
    return out.stdout.decode()


def concat_shards(tables):
    """Shards concatenated as docs/sweeps.md says: the first header, every row, sorted by index."""
    header = tables[0].splitlines()[0]
    rows = [line for t in tables for line in t.splitlines()[1:]]
    rows.sort(key=lambda line: int(line.split(",", 1)[0]))
    return header + "\n" + "".join(r + "\n" for r in rows)
