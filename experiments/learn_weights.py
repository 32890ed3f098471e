"""Learn per-match weights end to end through Algorithm 2's weighted L1 LP (dualoutlier_jax.diff).

Synthetic homographies (``paper_homography_scene``, heavy contamination) with one per-match feature, a
noisy "match score" that is larger on average for true matches (as a descriptor distance ratio would
be), ``score = N(1, sigma)`` for inliers and ``N(0, sigma)`` for outliers. The model is
``w_i = softplus(a * score_i + b)``, initialised at ``a = 0, w_i = 1`` (plain Algorithm 2). The loss is
the mean squared transfer distance, in pixels, between the homography of the weighted L1 solution and
the true one over the true inliers' source points:

    loss = mean_i || pi(H(x*(w)) src_i) - pi(H_true src_i) ||^2.

The LP vertex ``x*(w)`` is piecewise constant in ``w`` (zero gradient), so training differentiates the
entropically smoothed program (``smoothing = eps`` in internal units, see ``dualoutlier_jax.diff.smooth``);
evaluation uses the exact LP (``smoothing = 0``) on held-out scenes. Adam written in JAX (optax is not
installed). Writes loss_curve.png, results.json and README.md to --out.

    python experiments/learn_weights.py --out experiments/results/learn_weights
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dualoutlier_jax.diff import l1_solution
from dualoutlier_jax.problems.homography import homography_from_x, homography_problem
from dualoutlier_jax.synthetic import paper_homography_scene


def make_scenes(seeds, num_points, outlier_fraction, score_sigma):
    scenes = [paper_homography_scene(int(s), num_points=num_points, outlier_fraction=outlier_fraction) for s in seeds]
    rng = np.random.default_rng(int(seeds[0]) + 12345)
    src = np.stack([s.src for s in scenes])
    dst = np.stack([s.dst for s in scenes])
    inlier = np.stack([~s.is_outlier for s in scenes])
    score = inlier.astype(float) + score_sigma * rng.normal(size=inlier.shape)
    H_true = np.stack([s.H_true for s in scenes])
    return {k: jnp.asarray(v) for k, v in dict(src=src, dst=dst, inlier=inlier, score=score, H_true=H_true).items()}


def transfer(H, points):
    hom = jnp.concatenate([points, jnp.ones(points.shape[:-1] + (1,))], axis=-1) @ H.T
    return hom[..., :2] / hom[..., 2:]


def scene_loss(params, src, dst, inlier, score, H_true, *, delta, smoothing):
    weights = jax.nn.softplus(params["a"] * score + params["b"])
    problem = homography_problem(src, dst, delta, "linf")
    sol = l1_solution(problem, weights, smoothing=smoothing)
    H = homography_from_x(problem, sol.x)
    err = jnp.sum((transfer(H, src) - transfer(H_true, src)) ** 2, axis=-1)
    return jnp.sum(jnp.where(inlier, err, 0.0)) / jnp.sum(inlier)


def batch_loss(params, data, *, delta, smoothing):
    per = jax.vmap(lambda *a: scene_loss(params, *a, delta=delta, smoothing=smoothing))(
        data["src"], data["dst"], data["inlier"], data["score"], data["H_true"]
    )
    return jnp.mean(per), per


def adam(grads, state, params, lr, beta1=0.9, beta2=0.999, tiny=1e-8):
    step = state["step"] + 1
    m = jax.tree_util.tree_map(lambda m, g: beta1 * m + (1 - beta1) * g, state["m"], grads)
    v = jax.tree_util.tree_map(lambda v, g: beta2 * v + (1 - beta2) * g * g, state["v"], grads)
    new = jax.tree_util.tree_map(
        lambda p, m, v: p - lr * (m / (1 - beta1**step)) / (jnp.sqrt(v / (1 - beta2**step)) + tiny), params, m, v
    )
    return new, {"step": step, "m": m, "v": v}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="experiments/results/learn_weights")
    parser.add_argument("--train", type=int, default=16)
    parser.add_argument("--test", type=int, default=32)
    parser.add_argument("--points", type=int, default=60)
    parser.add_argument("--outlier-fraction", type=float, default=1.0)
    parser.add_argument("--score-sigma", type=float, default=0.5)
    parser.add_argument("--delta", type=float, default=3.0)
    parser.add_argument("--smoothing", type=float, default=0.02)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--lr", type=float, default=0.1)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train = make_scenes(np.arange(args.train), args.points, args.outlier_fraction, args.score_sigma)
    test = make_scenes(1000 + np.arange(args.test), args.points, args.outlier_fraction, args.score_sigma)
    params = {"a": jnp.zeros(()), "b": jnp.log(jnp.expm1(1.0))}
    state = {"step": 0, "m": jax.tree_util.tree_map(jnp.zeros_like, params)}
    state["v"] = jax.tree_util.tree_map(jnp.zeros_like, params)
    value_and_grad = jax.jit(
        jax.value_and_grad(lambda p, d: batch_loss(p, d, delta=args.delta, smoothing=args.smoothing)[0])
    )
    evaluate = {
        name: jax.jit(lambda p, d, eps=eps: batch_loss(p, d, delta=args.delta, smoothing=eps)[1])
        for name, eps in (("exact", 0.0), ("smoothed", args.smoothing))
    }

    def summary(p):
        res = {}
        for split, data in (("train", train), ("test", test)):
            for name, fn in evaluate.items():
                per = np.asarray(fn(p, data))
                res[f"{split}_{name}"] = {
                    "mean_sq_px": float(per.mean()),
                    "median_rms_px": float(np.median(np.sqrt(per))),
                    "mean_rms_px": float(np.mean(np.sqrt(per))),
                }
        return res

    before = summary(params)
    history = []
    start = time.perf_counter()
    for step in range(args.steps):
        loss, grads = value_and_grad(params, train)
        history.append(float(loss))
        params, state = adam(grads, state, params, args.lr)
        print(f"step {step:3d} loss {float(loss):.4f} a {float(params['a']):+.3f} b {float(params['b']):+.3f}")
    train_seconds = time.perf_counter() - start
    after = summary(params)
    result = {
        "args": vars(args),
        "params": {k: float(v) for k, v in params.items()},
        "loss_history": history,
        "train_seconds": train_seconds,
        "before": before,
        "after": after,
        "device": str(jax.devices()[0]),
    }
    (out / "results.json").write_text(json.dumps(result, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(history)
    ax.set_xlabel("Adam step")
    ax.set_ylabel("training loss (smoothed LP), px$^2$")
    ax.set_yscale("log")
    ax.set_title("Learning match weights through Algorithm 2")
    fig.tight_layout()
    fig.savefig(out / "loss_curve.png", dpi=120)
    rows = []
    for key in ("train_exact", "test_exact", "train_smoothed", "test_smoothed"):
        b, a = before[key], after[key]
        rows.append(
            f"| {key} | {b['mean_rms_px']:.3f} | {a['mean_rms_px']:.3f} | {b['median_rms_px']:.3f} | "
            f"{a['median_rms_px']:.3f} |"
        )
    md = [
        "# Learning per-match weights through the weighted L1 LP",
        "",
        "Command: `python experiments/learn_weights.py --out experiments/results/learn_weights` (defaults:"
        f" {args.train} training / {args.test} held-out scenes, {args.points} inliers + "
        f"{args.outlier_fraction:g}x as many outliers, delta {args.delta} px, smoothing eps {args.smoothing},"
        f" {args.steps} Adam steps, lr {args.lr}). CPU run, sharing 2 cores with other jobs;"
        f" training took {train_seconds:.1f} s.",
        "",
        "Model `w_i = softplus(a score_i + b)`, start `a = 0` (all weights 1, plain Algorithm 2);"
        f" learned a = {float(params['a']):.3f}, b = {float(params['b']):.3f}.",
        "RMS transfer distance (pixels) between the solution's homography and the true one on the true"
        " inliers, per scene, mean and median over scenes; `exact` = exact LP vertex (eps = 0), `smoothed` ="
        " the program trained on.",
        "",
        "| split / program | mean RMS before | mean RMS after | median RMS before | median RMS after |",
        "|---|---|---|---|---|",
        *rows,
        "",
        "![loss](loss_curve.png)",
    ]
    (out / "README.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)  # a benchmark is an application: it runs in float64
    main()
