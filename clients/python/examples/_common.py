"""What the examples share: command-line options, the client import, the model's constants."""
import argparse
import os
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # clients/python: the biped_client package

import matplotlib  # noqa: E402

matplotlib.use("Agg")  # files only, no display

# Table I: whole-body mass and weight (docs/model.md)
MASS = 73.3
G = 9.81
WEIGHT = MASS * G
ETA = 0.93
TOUCHDOWN_LENGTH = 0.8  # l0, the landing-leg length (parameter touchdown_length)


def options(description, figure):
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--url", default=os.environ.get("BIPED_URL", "ws://127.0.0.1:8080/ws"),
                   help="server WebSocket URL (default $BIPED_URL or ws://127.0.0.1:8080/ws)")
    p.add_argument("--out", default=str(HERE.parents[2] / "docs" / "figures" / figure),
                   help=f"the PNG to write (default docs/figures/{figure})")
    return p


def save(fig, path):
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
