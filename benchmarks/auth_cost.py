"""What the team's key costs: HMAC-SHA256 tags in µs per MB, and as a share of a round.

    python benchmarks/auth_cost.py [--rounds 20]

1. Signing (one pass over the payload for both ring neighbours) and verifying one message,
   float32 payloads of 0.1 to 50 MB, in this process (1 thread; median of 7 repeats).
2. Two real 3-agent C-ADMM runs on a ring (model=small, procedural scene), one without and one
   with a key (``DDNERF_SECRET_FILE``): each agent's time per round (compute + comm + wait),
   and the share a round's tags take (one signing pass, two verifications) at that run's
   message size.

Writes benchmarks/results/trust.md (the "Authentication cost" section, replacing it);
run folders go to benchmarks/runs/trust/.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch
from common import REPO, machine, machine_block, run_job

from ddnerf.comm import auth

SIZES_MB = (0.1, 1.0, 10.0, 50.0)
RESULTS = REPO / "benchmarks" / "results" / "trust.md"
SECTION = "## Authentication cost"


def timed(fn, repeats: int = 7) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def tag_seconds(nbytes: int) -> tuple[float, float]:
    """(seconds to sign one payload for 2 receivers, seconds to verify one message)."""
    signer = auth.Signer(os.urandom(32), os.urandom(16))
    x = torch.randn(max(nbytes // 4, 1))
    tags = signer.message_tags(x, 0, [1, 2], 5)
    sign = timed(lambda: signer.message_tags(x, 0, [1, 2], 5))
    verify = timed(lambda: signer.message_ok(x, 0, 1, 5, tags[1]))
    return sign, verify


def run_pair(rounds: int, out: Path) -> dict[str, dict]:
    key = out / "team.key"
    out.mkdir(parents=True, exist_ok=True)
    key.write_text(os.urandom(32).hex() + "\n")
    key.chmod(0o600)
    args = ["agents=3", "topology=ring", "model=small", f"train.rounds={rounds}"]
    args += ["train.log_every=10", "train.checkpoint_every=0"]
    runs = {}
    for name in ("without a key", "with a key"):
        if name == "with a key":
            os.environ[auth.KEY_ENV] = str(key)
        try:
            runs[name] = run_job(args, out / name.replace(" ", "-"))
        finally:
            os.environ.pop(auth.KEY_ENV, None)
    runs["args"] = args
    return runs


def round_s(results: dict) -> float:
    """Mean seconds per round over the agents: (compute + comm + wait) / rounds."""
    per = [a["compute_s"] + a["comm_s"] + a["wait_s"] for a in results["per_agent"]]
    return statistics.mean(per) / results["rounds"]


def comm_s(results: dict) -> float:
    per = [a["comm_s"] for a in results["per_agent"]]
    return 1e3 * statistics.mean(per) / results["rounds"]


def report(rounds: int) -> str:
    torch.set_num_threads(1)
    rows = ["| payload | sign (2 receivers) | verify one | sign µs/MB | verify µs/MB |"]
    rows.append("|---|---|---|---|---|")
    for mb in SIZES_MB:
        sign, verify = tag_seconds(int(mb * 1e6))
        rows.append(
            f"| {mb:g} MB | {1e6 * sign:.0f} µs | {1e6 * verify:.0f} µs | "
            f"{1e6 * sign / mb:.0f} | {1e6 * verify / mb:.0f} |"
        )
    runs = run_pair(rounds, REPO / "benchmarks" / "runs" / "trust" / "auth")
    args = runs.pop("args")
    msg = runs["with a key"]["communication"]["message_bytes"]
    sign, verify = tag_seconds(msg - 64)
    per_round = sign + 2 * verify
    table = ["| run | message bytes | s per round | comm ms per round | mean PSNR |"]
    table.append("|---|---|---|---|---|")
    for name, res in runs.items():
        table.append(
            f"| {name} | {res['communication']['message_bytes']} | {round_s(res):.3f} | "
            f"{comm_s(res):.2f} | {res['mean']['psnr']:.3f} |"
        )
    share = per_round / round_s(runs["without a key"])
    same = runs["with a key"]["mean"]["psnr"] == runs["without a key"]["mean"]["psnr"]
    return "\n".join(
        [
            SECTION,
            "",
            f"Produced by `python benchmarks/auth_cost.py --rounds {rounds}`. "
            "The machine was shared with other jobs (2 cores for several workers): times are "
            "indicative, the ratios within one table are what to read.",
            "",
            machine_block(machine()),
            "",
            "Tags of one message (float32 payload, 1 thread, median of 7):",
            "",
            *rows,
            "",
            "Real runs: `python -m ddnerf.train " + " ".join(args) + "`, once without and once "
            f"with `{auth.KEY_ENV}` (3 agents on a ring, so one signing pass and two "
            "verifications per agent and round):",
            "",
            *table,
            "",
            f"A round's tags at {msg} bytes per message take {1e6 * per_round:.0f} µs "
            f"(sign {1e6 * sign:.0f} µs + 2 × verify {1e6 * verify:.0f} µs): "
            f"{100 * share:.3f} % of the keyless run's {round_s(runs['without a key']):.3f} s "
            f"round. The key adds {auth.TAG_BYTES} bytes to each message's header. Same PSNR "
            f"with and without the key: {'yes, bit for bit' if same else 'no'}.",
            "",
        ]
    )


def write_section(title: str, text: str) -> None:
    """Puts ``text`` (starting with the heading ``title``) into trust.md, in place of an older
    section of that title; atomically."""
    old = RESULTS.read_text() if RESULTS.exists() else "# Trust\n\n"
    if title in old:
        head, _, rest = old.partition(title)
        tail = rest[rest.find("\n## ") :] if "\n## " in rest else ""
        old = head + text.rstrip("\n") + "\n" + tail
    else:
        old = old.rstrip("\n") + "\n\n" + text
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text(old)
    tmp.replace(RESULTS)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20)
    section = report(parser.parse_args().rounds)
    write_section(SECTION, section)
    print(section)
    print(json.dumps({"written": str(RESULTS.relative_to(REPO))}))
