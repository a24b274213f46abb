"""Where a training step of the paper's NeRF goes, and what two candidate rewrites of its
field's forward would change.

The step is centralised ``model=nerf`` (8×256 trunk with a skip, coarse and fine networks,
64 + 128 samples per ray) on lego 100×100 (``dataset=blender dataset.downscale=2``), ``--rays``
rays, Adam. Every variant starts from the same fresh field and takes the same batches:

- ``as is``: ``models.nerf.NeRFField.forward``;
- ``skip as two products``: the skip layer's product on [γ(x), h] as W_x γ(x) + W_h h + b
  (two products of views of its weight, no concatenated copy of the input);
- ``in-place ReLU``: every ReLU written over the layer's output instead of to a new tensor.

Times are ms per step (median of ``--rounds`` interleaved rounds of ``--steps`` steps); then
torch.profiler's top operators by self CPU time per variant.

    python benchmarks/nerf_step.py --data PATH --out benchmarks/results/nerf_step.md
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import tempfile
import types
from pathlib import Path

import torch
import torch.nn.functional as F
from common import default_data_root, machine, machine_block, resolved
from fast_step import interleaved_ms, profile_sections, profile_table, stepper

from ddnerf.config import to_config
from ddnerf.data import load_dataset
from ddnerf.io import write_text
from ddnerf.models import build_model


def forward_variant(self, points, dirs, split_skip: bool, relu):  # noqa: ANN001
    """`NeRFField.forward` with the skip layer split into two products or not, and `relu`."""
    x_enc = self.pos_enc(points)
    h = x_enc
    for i, layer in enumerate(self.trunk):
        if split_skip and i - 1 in self.skips:
            w_x, w_h = layer.weight.split((x_enc.shape[-1], h.shape[-1]), dim=1)
            h = relu(F.linear(h, w_h, layer.bias) + F.linear(x_enc, w_x))
        else:
            h = relu(layer(h))
        if not split_skip and i in self.skips:
            h = torch.cat((x_enc, h), dim=-1)
    sigma = F.relu(self.sigma_head(h)).squeeze(-1)
    if self.use_viewdirs:
        d_enc = self.dir_enc(F.normalize(dirs, dim=-1))
        w_f, w_d = self.view_layer.weight.split((h.shape[-1], d_enc.shape[-1]), dim=1)
        h = relu(F.linear(self.feature(h), w_f, self.view_layer.bias) + F.linear(d_enc, w_d))
    return torch.sigmoid(self.rgb_head(h)), sigma


VARIANTS = {
    "as is": None,
    "skip as two products": {"split_skip": True, "relu": F.relu},
    "in-place ReLU": {"split_skip": False, "relu": F.relu_},
}
"""Each variant by name: `forward_variant`'s options, or None for the field as it is."""


def overrides(data: Path, rays: int) -> list[str]:
    return [
        "model=nerf", "dataset=blender", f"dataset.root={data / 'nerf_synthetic/lego'}",
        "dataset.downscale=2", "algorithm=centralized", "agents=1", f"train.batch_rays={rays}",
    ]


def variant(cfg, model, views, name: str):  # noqa: ANN001
    """A training step of a copy of `model`, its fields' forward the variant's."""
    model = copy.deepcopy(model)
    options = VARIANTS[name]
    if options is not None:
        for field in (model.coarse, model.fine):
            forward = types.MethodType(forward_variant, field)
            field.forward = lambda p, d, forward=forward: forward(p, d, **options)
    return stepper(cfg, model, views, seed=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default_data_root())
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if not (args.data / "nerf_synthetic" / "lego").is_dir():
        sys.exit(f"lego not found under {args.data}; pass --data PATH")
    torch.set_num_threads(args.threads)
    cfg = to_config(resolved(overrides(args.data, args.rays)))
    with tempfile.TemporaryDirectory() as tmp:
        train, _ = load_dataset(cfg.dataset, Path(tmp))
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model)
    steps = {name: variant(cfg, model, train, name) for name in VARIANTS}
    times = interleaved_ms(steps, args.rounds, args.steps)
    tables = {name: profile_table(step, 2, 14) for name, step in steps.items()}
    text = report(args, machine(), times, tables)
    print(text)
    if args.out:
        write_text(args.out, text.replace(str(args.data), "PATH"))


def report(args, mach, times, tables) -> str:  # noqa: ANN001
    base = statistics.median(times["as is"])
    lines = [
        "# The paper's NeRF: one training step as it is and rewritten two ways (lego 100×100)",
        "",
        f"Command: `python benchmarks/nerf_step.py {' '.join(sys.argv[1:])}`",
        "",
        machine_block(mach),
        f"- Load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores",
        f"- Config: `{' '.join(overrides(Path('DATA'), args.rays))}`, {args.threads} threads, "
        "a fresh field; the variants ran interleaved, so their ratio is the comparison.",
        "",
        "| variant | ms per step (median of rounds) | speed-up |",
        "| --- | --- | --- |",
    ]
    for name, ts in times.items():
        median = statistics.median(ts)
        lines.append(f"| {name} | {median:.0f} | {base / median:.2f}x |")
    lines += profile_sections(tables, 2)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
