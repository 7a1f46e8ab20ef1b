"""Render time against the number of textures in a scene (``mi-ellipse bench --texture-count``).

Command lines (from the repository root)::

    mi-ellipse bench --texture-count --out docs                 # N = 1, 8, 32, 128: minutes
    mi-ellipse bench --texture-count --quick --out out/tc       # N = 1, 8, fewer renders
    mi-ellipse bench --texture-count --film box --film gaussian --out out/tc

The scene: N rectangles on a k x k grid (k = ceil(sqrt(N))) over the same
8 x 8 square, so that the pixels' work is about the same for every N, each a
``diffuse`` BSDF with a texture of its own, random RGB texels (fixed seed)
of sizes cycling through :data:`SIZES`, under a ``constant`` environment;
320 x 240, 4 spp, ``max_depth`` 2, a box film (``--film gaussian`` for
Mitsuba's default). Two setups: Mitsuba's ``bitmap`` (``filter_type``
bilinear) with ``path``, and ``ellipse_bitmap`` (its defaults) with
``ellipse_path``.

Why it matters: Mitsuba traces a virtual call over BSDFs by tracing every
instance, and a Python texture's ``eval`` is traced again on every
``mi.render`` (the kernel is cached, the tracing is not). So the cost of a
texture grows with N in the *tracing* part of each render, while the
execution part stays about constant; ``dr.freeze`` replays the recorded
kernels and removes the tracing.

What is measured, for each N and setup, with one scene loaded at a time (a
second loaded scene changes the first's kernels) and ``gc.collect()`` between
scenes and before a frozen function is created and first called:

``first``
    The first render (tracing, compiling, running); the kernel cache may be
    warm from an earlier process, so the kernels' code generation and LLVM
    times and cache hits come from ``dr.kernel_history()`` beside it.
``trace`` / ``execution`` / ``total``
    The next ``runs`` renders, unfrozen: the time until ``mi.render``
    returns (tracing), the sum of the kernels' ``execution_time``, and the
    wall time to ``dr.sync_thread()``; medians.
``frozen``
    ``dr.freeze(lambda scene, seed: mi.render(scene, spp=spp, seed=seed))``
    called with ``seed=mi.UInt32(k)`` after the unfrozen renders: the calls
    that recorded (``f.n_recordings``; with ``auto_opaque`` the second call
    records again, the seed having changed from one literal to another, and
    it is opaque from then on), and the median of ``runs`` replays. Every
    frozen image is compared with the unfrozen render of the same seed.
"""
from __future__ import annotations

import gc
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

__all__ = ["Plan", "FULL", "QUICK", "SIZES", "SETUPS", "FILMS", "scene_dict", "measure",
           "sweep", "summarise", "machine", "run_texture_count"]

#: Texture sizes (width, height), cycled through by the rectangles.
SIZES = ((128, 128), (200, 96), (64, 300), (333, 77), (512, 512))
#: The two setups: label, texture plugin (with its parameters), integrator.
SETUPS = {
    "bitmap": ("path + bitmap (bilinear)", {"type": "bitmap", "filter_type": "bilinear"},
               "path"),
    "ellipse": ("ellipse_path + ellipse_bitmap", {"type": "ellipse_bitmap"}, "ellipse_path"),
}
FILMS = ("box", "gaussian")
SEED = 1  # numpy seed of the texels


@dataclass(frozen=True)
class Plan:
    counts: Tuple[int, ...] = (1, 8, 32, 128)  # numbers of textures N
    runs: int = 5                              # renders after the first; frozen replays
    width: int = 320
    height: int = 240
    spp: int = 4
    max_depth: int = 2
    films: Tuple[str, ...] = ("box",)          # rfilter of the film

    def with_films(self, films: Optional[Sequence[str]]) -> "Plan":
        return self if not films else replace(self, films=tuple(dict.fromkeys(films)))


FULL = Plan()
QUICK = Plan(counts=(1, 8), runs=3)


# ---------------------------------------------------------------- scene
def scene_dict(n: int, setup: str, film: str = "box", width: int = 320, height: int = 240,
               spp: int = 4, max_depth: int = 2) -> dict:
    """The ``mi.load_dict`` dictionary of ``n`` textured rectangles."""
    import mitsuba as mi
    if setup not in SETUPS:
        raise ValueError(f"scene_dict(): unknown setup '{setup}', must be one of: "
                         f"{', '.join(SETUPS)}")
    if film not in FILMS:
        raise ValueError(f"scene_dict(): unknown film '{film}', must be one of: "
                         f"{', '.join(FILMS)}")
    _, texture, integrator = SETUPS[setup]
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "integrator": {"type": integrator, "max_depth": max_depth},
         "sensor": {"type": "perspective", "fov": 60,
                    "to_world": T().look_at(origin=[0, -7, 5], target=[0, 0, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": width, "height": height,
                             "rfilter": {"type": film}},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "env": {"type": "constant"}}
    rng = np.random.default_rng(SEED)
    k = int(np.ceil(np.sqrt(n)))   # a k x k grid over the same 8 x 8 square for every n
    for i in range(n):
        w, h = SIZES[i % len(SIZES)]
        tex = dict(texture, data=mi.TensorXf(rng.random((h, w, 3), dtype=np.float32)),
                   raw=True)
        x, y = i % k - (k - 1) / 2, i // k - (k - 1) / 2
        d[f"rect{i:03d}"] = {"type": "rectangle",
                             "to_world": T().translate([x * 8 / k, y * 8 / k, 0]).scale(4 / k),
                             "bsdf": {"type": "diffuse", "reflectance": tex}}
    return d


# ---------------------------------------------------------------- timing
def _kernels() -> dict:
    """The kernels run since the last call (``dr.kernel_history()``, which
    it clears): JIT kernels, their cache hits, code generation and LLVM ms,
    and the execution ms of all (memsets and reductions included)."""
    import drjit as dr
    every = dr.kernel_history()
    h = [k for k in every if k.get("type") == dr.KernelType.JIT]
    return {"kernels": len(h), "cache_hits": sum(int(k.get("cache_hit", 0)) for k in h),
            "codegen_ms": sum(k.get("codegen_time", 0.0) for k in h),
            "backend_ms": sum(k.get("backend_time", 0.0) for k in h),
            "execution_ms": sum(k.get("execution_time", 0.0) for k in every)}


def _timed(fn, *args) -> Tuple[np.ndarray, dict]:
    """``fn(*args)`` to its image, evaluated: (image, times in ms)."""
    import drjit as dr
    _kernels()
    t0 = time.perf_counter()
    img = fn(*args)
    t1 = time.perf_counter()
    dr.eval(img)
    dr.sync_thread()
    t2 = time.perf_counter()
    return np.array(img, dtype=np.float32), dict(
        trace_ms=(t1 - t0) * 1e3, total_ms=(t2 - t0) * 1e3, **_kernels())


def _one_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return f"{type(e).__name__}: {lines[-1] if lines else ''}"


def _stats(values: Sequence[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "all": list(values)}


def measure(scene, spp: int, runs: int) -> dict:
    """First render, ``runs`` unfrozen renders and a frozen function's
    recordings and ``runs`` replays of ``scene`` (see the module docstring)."""
    import drjit as dr
    import mitsuba as mi

    def render(seed):
        return mi.render(scene, spp=spp, seed=seed)

    images = {}
    images[0], first = _timed(render, 0)
    rows = []
    for seed in range(1, runs + 1):
        images[seed], row = _timed(render, seed)
        rows.append(row)
    unfrozen = {k: _stats([r[k] for r in rows])
                for k in ("trace_ms", "execution_ms", "total_ms")}
    unfrozen["kernels"] = rows[-1]["kernels"]

    frozen = {"recordings": 0, "record_ms": [], "replays": [], "max_abs_diff": None,
              "error": None}
    gc.collect()
    f = dr.freeze(lambda scene, seed: mi.render(scene, spp=spp, seed=seed))
    gc.collect()
    replays, diffs, seed = [], [], 0
    try:
        while len(replays) < runs and seed < runs + 4:
            before = f.n_recordings
            img, row = _timed(f, scene, mi.UInt32(seed))
            if seed in images:
                diffs.append(float(np.max(np.abs(img - images[seed]))))
            (frozen["record_ms"] if f.n_recordings > before else replays).append(row)
            seed += 1
    except Exception as e:  # reported, not raised: the other setups still run
        frozen["error"] = _one_line(e)
    frozen["recordings"] = f.n_recordings
    frozen["record_ms"] = [r["total_ms"] for r in frozen["record_ms"]]
    if replays:
        frozen["replay_ms"] = _stats([r["total_ms"] for r in replays])
        frozen["replay_execution_ms"] = _stats([r["execution_ms"] for r in replays])
    frozen.pop("replays")
    frozen["max_abs_diff"] = max(diffs) if diffs else None
    del f
    gc.collect()
    return {"first": first, "unfrozen": unfrozen, "frozen": frozen}


def sweep(plan: Plan, progress: bool = True, log=print) -> List[dict]:
    """:func:`measure` for every film, N and setup of ``plan``, one scene
    loaded at a time."""
    import mitsuba as mi
    from tqdm import tqdm
    todo = [(film, n, setup) for film in plan.films for n in plan.counts for setup in SETUPS]
    records = []
    bar = tqdm(todo, desc="texture count", unit="scene", disable=not progress,
               dynamic_ncols=True)
    for film, n, setup in bar:
        bar.set_postfix_str(f"{film} N={n} {setup}")
        gc.collect()
        d = scene_dict(n, setup, film, plan.width, plan.height, plan.spp, plan.max_depth)
        t0 = time.perf_counter()
        scene = mi.load_dict(d)
        load_ms = (time.perf_counter() - t0) * 1e3
        del d
        rec = {"film": film, "n": n, "setup": setup, "load_ms": load_ms,
               **measure(scene, plan.spp, plan.runs)}
        del scene
        gc.collect()
        records.append(rec)
        if rec["frozen"]["error"]:
            log(f"mi-ellipse bench: warning: {film} N={n} {setup}: dr.freeze failed: "
                f"{rec['frozen']['error']}", file=sys.stderr)
    return records


# ---------------------------------------------------------------- summary
#: The quantities compared: name, how to read it from a record.
QUANTITIES = {
    "first_ms": lambda r: r["first"]["total_ms"],
    "trace_ms": lambda r: r["unfrozen"]["trace_ms"]["median"],
    "execution_ms": lambda r: r["unfrozen"]["execution_ms"]["median"],
    "total_ms": lambda r: r["unfrozen"]["total_ms"]["median"],
    "frozen_record_ms": lambda r: (r["frozen"]["record_ms"] or [None])[0],
    "frozen_replay_ms": lambda r: r["frozen"].get("replay_ms", {}).get("median"),
}


def summarise(records: Sequence[dict]) -> dict:
    """Ratios ours / bitmap per film and N, and the cost per added texture,
    (t(N_max) - t(N_min)) / (N_max - N_min), per film and setup."""
    def ratio(a, b):
        return a / b if a is not None and b else None

    by = {(r["film"], r["n"], r["setup"]): r for r in records}
    films = list(dict.fromkeys(r["film"] for r in records))
    counts = sorted({r["n"] for r in records})
    ratios, per_texture = [], []
    for film in films:
        for n in counts:
            ours, ref = by.get((film, n, "ellipse")), by.get((film, n, "bitmap"))
            if ours and ref:
                ratios.append({"film": film, "n": n, **{
                    q: ratio(get(ours), get(ref)) for q, get in QUANTITIES.items()}})
        lo, hi = counts[0], counts[-1]
        for setup in SETUPS:
            a, b = by.get((film, lo, setup)), by.get((film, hi, setup))
            if a and b and hi > lo:
                per_texture.append({"film": film, "setup": setup, "n_from": lo, "n_to": hi, **{
                    q: (get(b) - get(a)) / (hi - lo) if None not in (get(a), get(b)) else None
                    for q, get in QUANTITIES.items()}})
    return {"ratios": ratios, "per_texture": per_texture}


def machine() -> dict:
    import drjit as dr
    import mitsuba as mi
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f
                        if ln.startswith("model name")), cpu)
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu, "cores": cores, "variant": mi.variant(), "mitsuba": mi.__version__,
            "drjit": dr.__version__, "python": platform.python_version(),
            "numpy": np.__version__, "date": datetime.now(timezone.utc).strftime("%Y-%m-%d")}


# ---------------------------------------------------------------- output
def _ms(v: Optional[float]) -> str:
    return "-" if v is None else (f"{v:.0f}" if v >= 100 else f"{v:.1f}")


def _x(v: Optional[float]) -> str:
    return "-" if v is None else f"{v:.2f}x"


def markdown(result: dict) -> str:
    plan, m = result["plan"], result["machine"]
    label = {k: v[0] for k, v in SETUPS.items()}
    sizes = ", ".join(f"{w}x{h}" for w, h in result["sizes"])
    out = [f"# Render time against the number of textures: {plan['width']}x{plan['height']}, "
           f"{plan['spp']} spp, max_depth {plan['max_depth']}, `{m['variant']}`", ""]
    if result.get("command"):
        out += [f"Command: `{result['command']}` ({result['seconds']:.0f} s).", ""]
    out += [f"Machine: {m['cpu']}, {m['cores']} cores; Mitsuba {m['mitsuba']}, Dr.Jit "
            f"{m['drjit']}, Python {m['python']}, numpy {m['numpy']}; {m['date']}.", "",
            f"N rectangles on a ⌈√N⌉² grid over one 8x8 square, each a `diffuse` BSDF with "
            f"its own random RGB texture (sizes cycling through {sizes}), "
            f"`constant` envmap. One scene loaded at a time. *first*: the first render "
            f"(tracing + compiling; kernels from the cache where *hits*), *codegen + LLVM* "
            f"from `dr.kernel_history()`. *trace* (until `mi.render` returns), *exec* (sum "
            f"of the kernels' `execution_time`) and *total*: medians of {plan['runs']} "
            f"unfrozen renders after the first. *frozen*: "
            f"`dr.freeze(lambda scene, seed: mi.render(scene, spp={plan['spp']}, seed=seed))` "
            f"with `seed=mi.UInt32(k)`: recordings (`f.n_recordings`; `auto_opaque` records "
            f"again at the second call, when the seed literal changes), the first "
            f"recording call, the median of {plan['runs']} replays, and the largest "
            f"difference of a frozen image from the unfrozen render of the same seed. "
            f"Times in ms."]
    if "gaussian" in plan["films"]:
        out[-1] += (f" With the gaussian film, the first render of ours in a process also "
                    f"tabulates the film kernel (`mi_ellipse.film_kernel`, numpy, once per "
                    f"process): in its N = {plan['counts'][0]} row.")
    out += ["",
            "| film | N | setup | load | first | codegen + LLVM | kernels (hits) | trace | exec "
            "| total | recordings | recording | replay | frozen vs unfrozen |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["records"]:
        fz, fi, un = r["frozen"], r["first"], r["unfrozen"]
        diff = "-" if fz["max_abs_diff"] is None else f"{fz['max_abs_diff']:.1e}"
        if fz["error"]:
            diff = f"failed: {fz['error']}"
        out.append(
            f"| {r['film']} | {r['n']} | {label[r['setup']]} | {_ms(r['load_ms'])} "
            f"| {_ms(fi['total_ms'])} | {_ms(fi['codegen_ms'] + fi['backend_ms'])} "
            f"| {fi['kernels']} ({fi['cache_hits']}) | {_ms(un['trace_ms']['median'])} "
            f"| {_ms(un['execution_ms']['median'])} | {_ms(un['total_ms']['median'])} "
            f"| {fz['recordings']} | {_ms((fz['record_ms'] or [None])[0])} "
            f"| {_ms(fz.get('replay_ms', {}).get('median'))} | {diff} |")
    head = "| first | trace | exec | total | frozen recording | frozen replay |"
    out += ["", f"## {label['ellipse']} / {label['bitmap']}", "", "| film | N " + head,
            "|---|---|---|---|---|---|---|---|"]
    for r in result["summary"]["ratios"]:
        out.append(f"| {r['film']} | {r['n']} | " + " | ".join(
            _x(r[q]) for q in QUANTITIES) + " |")
    pt = result["summary"]["per_texture"]
    if pt:
        lo, hi = pt[0]["n_from"], pt[0]["n_to"]
        out += ["", f"## Cost per added texture, (t({hi}) - t({lo})) / {hi - lo}, ms", "",
                "| film | setup " + head, "|---|---|---|---|---|---|---|---|"]
        for r in pt:
            out.append(f"| {r['film']} | {label[r['setup']]} | " + " | ".join(
                "-" if r[q] is None else f"{r[q]:.2f}" for q in QUANTITIES) + " |")
    return "\n".join(out) + "\n"


def run_texture_count(out_dir: Path, plan: Plan = FULL, progress: bool = True,
                      command: str = "", log=print) -> dict:
    """Run the sweep; write ``texture_count.json`` (raw numbers) and
    ``texture_count.md`` (tables) into ``out_dir``. Returns what the JSON holds."""
    import drjit as dr
    import mitsuba as mi
    if not mi.variant() or not mi.variant().startswith(("llvm_", "cuda_")):
        raise ValueError(f"run_texture_count(): dr.freeze needs a JIT variant (llvm_* or "
                         f"cuda_*), the active one is {mi.variant()}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    history = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        records = sweep(plan, progress=progress, log=log)
    finally:
        dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, history)
    result = {"command": command, "seconds": time.perf_counter() - t0, "machine": machine(),
              "plan": asdict(plan), "sizes": [list(s) for s in SIZES],
              "setups": {k: v[0] for k, v in SETUPS.items()}, "records": records,
              "summary": summarise(records)}
    (out_dir / "texture_count.json").write_text(json.dumps(result, indent=1))
    (out_dir / "texture_count.md").write_text(markdown(result))
    return result
