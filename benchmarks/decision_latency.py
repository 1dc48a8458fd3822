"""``run-task``'s decision latency against the bottles on the table, on this machine.

    .venv/bin/python benchmarks/decision_latency.py [-d datasets/demo] [--bottles 2 3 4 6 8]
        [--episodes 10] [--scene 4] [--json]

Runs our system (``run-task --scene N --episodes K``, the data set's active models, the
simulator) with scene type N's layout set to exactly B bottles, for each B, and times what the
robot computes between moves, apart from what the simulated world does:

* **grounding**: ``Grounder.ground`` on the captured picture (detection, the instruction's scores,
  the relation and bowl checks), once per episode;
* **listening**: the active policy's own time per bottle heard (features, the audio network's
  posteriors, the belief update and the choice of the next action), i.e. ``listen`` minus the
  sound-making actions it asks the driver for;
* the episode's wall time, the simulator's motion and sound synthesis included, for scale.

One torch thread, one warm-up episode first (loading, first calls). The layout change reaches
only the sampled scenes (the models are the data set's, trained on the usual bottle counts), so
the figures are costs, not accuracies.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from avgcli.grounding.infer import Grounder  # noqa: E402
from avgcli.manifest.io import Dataset  # noqa: E402
from avgcli.pipeline.run_task import RunTaskConfig, run_task  # noqa: E402
from avgcli.task import listen as listen_module  # noqa: E402


class Timers:
    """Wall seconds of the grounding calls and of the listening's own compute per bottle."""

    def __init__(self) -> None:
        self.ground: list[float] = []
        self.listen: list[float] = []
        self.actions: list[int] = []

    def install(self) -> Any:
        """Wrap the two calls; returns a function that puts them back."""
        ground, listen = Grounder.ground, listen_module.ActiveListen.listen
        timers = self

        def timed_ground(self: Grounder, *a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return ground(self, *a, **k)
            finally:
                timers.ground.append(time.perf_counter() - t0)

        def timed_listen(self: Any, perform: Any, *a: Any, **k: Any) -> Any:
            inside = [0.0, 0]

            def timed_perform(*pa: Any, **pk: Any) -> Any:
                t = time.perf_counter()
                try:
                    return perform(*pa, **pk)
                finally:
                    inside[0] += time.perf_counter() - t
                    inside[1] += 1

            t0 = time.perf_counter()
            try:
                return listen(self, timed_perform, *a, **k)
            finally:
                timers.listen.append(time.perf_counter() - t0 - inside[0])
                timers.actions.append(int(inside[1]))

        Grounder.ground = timed_ground  # type: ignore[method-assign]
        listen_module.ActiveListen.listen = timed_listen  # type: ignore[method-assign]

        def restore() -> None:
            Grounder.ground = ground  # type: ignore[method-assign]
            listen_module.ActiveListen.listen = listen  # type: ignore[method-assign]

        return restore


def with_bottles(ds: Dataset, scene: int, bottles: int) -> Dataset:
    """``ds`` with scene type ``scene`` laid out with exactly ``bottles`` bottles (in memory)."""
    m = ds.manifest.model_copy(deep=True)
    for i, st in enumerate(m.scene_types):
        if st.id == scene:
            layout = st.layout.model_copy(update={"bottles": (bottles, bottles)})
            m.scene_types[i] = st.model_copy(update={"layout": layout})
    return Dataset(root=ds.root, manifest=m)


def measure(root: Path, scene: int, bottles: int, episodes: int, seed: int) -> dict[str, Any]:
    ds = with_bottles(Dataset.open(root), scene, bottles)
    timers = Timers()
    restore = timers.install()
    opened = Dataset.__dict__["open"]  # the classmethod itself, put back as it was
    Dataset.open = lambda _folder: ds  # type: ignore[method-assign,assignment]
    try:
        t0 = time.perf_counter()
        res = run_task(RunTaskConfig(dataset=root, scene=scene, episodes=episodes, seed=seed))
        wall = time.perf_counter() - t0
    finally:
        Dataset.open = opened  # type: ignore[method-assign]
        restore()
    if res.error is not None:
        raise SystemExit(f"run-task with {bottles} bottles failed: {res.error}")
    report = res.reports[0]
    ms = [1000 * s for s in timers.listen]
    return {
        "bottles": bottles,
        "episodes": episodes,
        "otsr": report.otsr,
        "grounding_ms": round(1000 * statistics.median(timers.ground), 1),
        "bottles_heard_per_episode": round(len(ms) / episodes, 2),
        "listen_ms_per_bottle": round(statistics.median(ms), 1) if ms else None,
        "actions_per_bottle": round(statistics.mean(timers.actions), 2) if ms else None,
        "decision_ms_per_episode": round(
            (1000 * sum(timers.ground) + sum(ms)) / episodes, 1
        ),
        "episode_s": round(wall / episodes, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("-d", "--dataset", type=Path, default=REPO / "datasets" / "demo")
    ap.add_argument("--bottles", type=int, nargs="+", default=[2, 3, 4, 6, 8])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--scene", type=int, default=4, help="the scene type whose layout changes")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    root, bottles, episodes = a.dataset, a.bottles, a.episodes
    if not (root / "manifest.json").is_file():
        raise SystemExit(f"no data set at {root}; run `make demo` first or pass -d")
    measure(root, a.scene, bottles[0], 1, a.seed + 1)  # warm-up: loading, first calls
    rows = [measure(root, a.scene, b, episodes, a.seed) for b in bottles]
    if a.json:
        print(json.dumps({"dataset": str(root), "scene": a.scene, "rows": rows}, indent=2))
        return
    print(f"run-task --scene {a.scene} (our system), {episodes} episodes per row, one thread\n")
    print("| bottles | grounding, ms | bottles heard / episode | listening, ms / bottle "
          "| actions / bottle | decisions, ms / episode | episode, s (simulator included) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['bottles']} | {r['grounding_ms']} | {r['bottles_heard_per_episode']} | "
              f"{r['listen_ms_per_bottle']} | {r['actions_per_bottle']} | "
              f"{r['decision_ms_per_episode']} | {r['episode_s']} |")


if __name__ == "__main__":
    main()
