"""How long a model load takes to fail when the hub cannot be reached (downloads on, no network).

Each case runs in a fresh process with ``HF_HUB_OFFLINE`` unset and ``HF_ENDPOINT`` pointing at a
hub that cannot be reached, and times ``Generator(model=<an uncached hub id>)`` until its error (imports excluded):

* ``dns``: a host name that does not resolve (``.invalid``), as on a machine without network;
* ``no-hub``: an address with no hub behind it (``10.255.255.1``; a firewall that drops packets
  costs the probe's 1.5 s timeout, one that answers fails at once).

``--baseline`` also times huggingface_hub's own ``hf_hub_download`` of the same file in the same
conditions (what sq2img did before its hub probe: ~25 s of retries with DNS failing here).

    python benchmarks/bench_offline.py [--baseline] [--cases dns,no-hub]
"""

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENDPOINTS = {"dns": "https://sq2img-no-such-hub.invalid", "no-hub": "https://10.255.255.1"}
MODEL = "sq2img-bench/not-cached-model"
# Imports first (torch, diffusers: seconds on a busy machine), then the timed call, in the process.
SQ2IMG = f"""
import time, torch, diffusers
from sq2img.errors import Sq2imgError
from sq2img.generation import Generator
start = time.perf_counter()
try:
    Generator(model={MODEL!r}, device="cpu")
except Sq2imgError as exc:
    print(f"{{time.perf_counter() - start:.2f}}", exc)
"""
BASELINE = f"""
import time
from huggingface_hub import hf_hub_download
start = time.perf_counter()
try:
    hf_hub_download({MODEL!r}, "model_index.json")
except Exception as exc:
    print(f"{{time.perf_counter() - start:.2f}}", type(exc).__name__)
"""


def timed(code, endpoint):
    """``code``'s last output line (seconds, then the error) in a fresh process without HF_HUB_OFFLINE."""
    env = {key: value for key, value in os.environ.items() if key != "HF_HUB_OFFLINE"}
    env.update(HF_ENDPOINT=endpoint, PYTHONPATH=str(ROOT), HF_HUB_CACHE=str(ROOT / "out" / "bench_offline_cache"))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    lines = (done.stdout or done.stderr).strip().splitlines()
    seconds, _, message = (lines[-1] if lines else "nan (no output)").partition(" ")
    return float(seconds), message


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", action="store_true", help="also time huggingface_hub's own download")
    parser.add_argument("--cases", default="dns,no-hub")
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {os.getloadavg()[0]:.2f}")
    for case in args.cases.split(","):
        seconds, message = timed(SQ2IMG, ENDPOINTS[case])
        print(f"{case:<9} sq2img Generator: error after {seconds:5.2f} s: {message[:150]}")
        if args.baseline:
            seconds, message = timed(BASELINE, ENDPOINTS[case])
            print(f"{case:<9} hf_hub_download: {message} after {seconds:5.2f} s")


if __name__ == "__main__":
    main()
