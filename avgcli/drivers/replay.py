"""The replay driver: the paper's offline protocol as a driver.

It serves *recorded* data instead of touching hardware. Scenes come from the data set's
recorded scene snapshots; when a bottle is picked and an action performed, it returns one
recorded clip of that bottle's true contents and that action, drawn from the pool of the
chosen split (default: test), so a closed-loop run can be replayed offline. An action performed
again on the same bottle hears a clip of the pool it has not heard yet (drawn without
replacement); only once every clip of the pool was heard does one repeat (``meta["replayed"]``).

Options (``--driver-opt key=value``):
    dataset: the data set folder to serve from (required).
    split: which split's clips to serve, ``train``, ``val``, ``test`` or ``all`` (default test).
        Splits come from the audio table when it exists, else every clip is served.
    clip_cache_mb: decoded clips kept in memory (default 512; 0: decode every time). Table III
        runs two systems on the same clips, so each clip is decoded once, not once per hearing.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile as sf

from avgcli.drivers.base import ActionSpec, Clip, Driver, DriverError, Frame, Target, now
from avgcli.layout import BOTTLE, BOWL, Layout, SceneObject
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import SceneType
from avgcli.seeding import stable_seed


class ReplayDriver(Driver):
    """Serve recorded scenes and clips from a data set's pools."""

    name = "replay"
    description = "serves recorded scenes and clips from a data set (offline protocol)"

    def __init__(self, options: dict[str, Any] | None = None) -> None:
        super().__init__(options)
        if "dataset" not in self.options:
            raise ValueError("dataset=PATH is required (the data set to replay from)")
        self.split = str(self.options.get("split", "test"))
        if self.split not in ("train", "val", "test", "all"):
            raise ValueError(f"split={self.split!r}; choose train, val, test or all")
        self.ds = Dataset.open(Path(str(self.options["dataset"])))
        self._pools: dict[tuple[str, str], list[str]] | None = None
        self._layout: Layout | None = None
        self._rgb: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self._held: SceneObject | None = None
        self._held_contents: str | None = None
        self._seed = 0
        self._draws: dict[tuple[str, str], list[int]] = {}  # pool indices heard so far
        self._cache_budget = int(float(self.options.get("clip_cache_mb", 512)) * 2**20)
        self._cache: OrderedDict[str, tuple[np.ndarray, int]] = OrderedDict()
        self._cache_bytes = 0

    # -- pools -----------------------------------------------------------------------------
    def pools(self) -> dict[tuple[str, str], list[str]]:
        """Clip paths (relative to the data set) by ``(contents, action)`` for the split."""
        if self._pools is None:
            splits = self._clip_splits()
            pools: dict[tuple[str, str], list[str]] = {}
            for rec in self.ds.manifest.recordings:
                if rec.kind != "audio" or rec.object is None or rec.action is None:
                    continue
                if self.split != "all" and splits and splits.get(rec.id) != self.split:
                    continue
                pools.setdefault((rec.object, rec.action), []).append(rec.path)
            if not pools:
                raise DriverError(
                    f"replay: {self.ds.root} has no recorded clips in split {self.split!r}; "
                    "record some with `avg record --all` and run `avg build-dataset`"
                )
            self._pools = pools
        return self._pools

    def _clip_splits(self) -> dict[str, str]:
        if "audio" not in self.ds.manifest.tables:
            return {}
        from avgcli.tables import read_table

        t = read_table(self.ds, "audio", columns=["clip_id", "split"]).to_pydict()
        return dict(zip(t["clip_id"], t["split"], strict=True))

    # -- set-up ----------------------------------------------------------------------------
    def use_scene(self, rgb: np.ndarray, depth: np.ndarray, layout: Layout, seed: int) -> None:
        """Serve this recorded scene (RGB uint8 (H,W,3), depth metres (H,W), true layout)."""
        self._rgb, self._depth, self._layout = rgb, depth, Layout.from_json(layout.to_json())
        self._seed, self._draws, self._held = seed, {}, None

    def new_scene(self, scene_type: SceneType, seed: int) -> None:
        scenes = [
            r
            for r in self.ds.manifest.recordings
            if r.kind == "scene"
            and r.scene_type == scene_type.id
            and (self.split == "all" or r.split == self.split)
        ]
        if not scenes:
            raise DriverError(
                f"replay: no recorded scenes of type {scene_type.id} in split {self.split!r}; "
                f"record them with `avg record --scene {scene_type.id}`"
            )
        rec = scenes[np.random.default_rng(seed).integers(len(scenes))]
        meta = json.loads(self.ds.path(rec.sidecar).read_text())
        bgr = cv2.imread(str(self.ds.path(rec.path)), cv2.IMREAD_COLOR)
        depth_u16 = cv2.imread(str(self.ds.path(meta["depth"])), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth_u16 is None or meta.get("layout") is None:
            raise DriverError(f"replay: scene {rec.id} is unreadable or has no layout")
        depth = depth_u16.astype(np.float32) * float(meta["depth_scale"])
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        self.use_scene(rgb, depth, Layout.from_json(meta["layout"]), seed)

    def hand_over(self, contents: str, fill: float, take: int, seed: int) -> None:
        self._held, self._held_contents = None, contents
        self._seed, self._draws = stable_seed(seed, contents, take), {}

    # -- the action space ------------------------------------------------------------------
    def capture(self) -> Frame:
        if self._rgb is None or self._depth is None or self._layout is None:
            raise DriverError("replay: no scene loaded; call new_scene() or use_scene() first")
        layout = Layout.from_json(self._layout.to_json())
        return Frame(rgb=self._rgb.copy(), depth=self._depth.copy(), timestamp=now(), layout=layout)

    def pick(self, target: Target) -> None:
        if self._layout is None:
            raise DriverError("replay: no scene to pick from")
        if self._held is not None:
            raise DriverError("replay: the hand already holds a bottle")
        bottle = _nearest(self._layout, target, BOTTLE)
        self._held, self._held_contents = bottle, bottle.contents

    def perform(self, action: ActionSpec) -> Clip:
        if self._held_contents is None:
            raise DriverError(f"replay: {action.name} with an empty hand; pick a bottle first")
        pool = self.pools().get((self._held_contents, action.name))
        if not pool:
            raise DriverError(
                f"replay: no recorded {action.name!r} clip of {self._held_contents!r} in split "
                f"{self.split!r}"
            )
        held_id = self._held.id if self._held is not None else "hand"
        # The n-th clip of one bottle and action is the same whatever was performed before, so
        # two policies that listen in another order or fewer times hear the same clips; an
        # action performed again hears a clip not heard yet (a repeat only once all were).
        heard = self._draws.setdefault((held_id, action.name), [])
        rng = np.random.default_rng(stable_seed(self._seed, held_id, action.name, len(heard)))
        fresh = [i for i in range(len(pool)) if i not in heard]
        replayed = not fresh
        if replayed:
            fresh = list(range(len(pool)))
            del heard[:]  # a new round over the pool
        pick = fresh[int(rng.integers(len(fresh)))]
        heard.append(pick)
        rel = pool[pick]
        samples, sr = self._decode(rel)
        return Clip(
            samples=samples,
            sample_rate=int(sr),
            action=action.name,
            started=now(),
            duration_s=len(samples) / sr,
            meta={"contents": self._held_contents, "source": rel, "replayed": replayed},
        )

    def _decode(self, rel: str) -> tuple[np.ndarray, int]:
        """The clip at ``rel`` as mono float32 samples (a fresh copy) and its sample rate, Hz;
        the most recently served clips stay decoded within ``clip_cache_mb``."""
        hit = self._cache.get(rel)
        if hit is not None:
            self._cache.move_to_end(rel)
            return hit[0].copy(), hit[1]
        samples, sr = sf.read(self.ds.path(rel), dtype="float32", always_2d=False)
        if samples.ndim == 2:
            samples = samples.mean(axis=1)
        if samples.nbytes <= self._cache_budget:
            self._cache[rel] = (samples.copy(), int(sr))
            self._cache_bytes += samples.nbytes
            while self._cache_bytes > self._cache_budget:
                _, (old, _sr) = self._cache.popitem(last=False)
                self._cache_bytes -= old.nbytes
        return samples, int(sr)

    def place(self, target: Target) -> None:
        if self._held is None or self._layout is None:
            raise DriverError("replay: place without a picked bottle")
        bowl = _nearest(self._layout, target, BOWL)
        self._held.in_bowl = bowl.id
        self._held = None
        self._held_contents = None

    def put_back(self) -> None:
        if self._held is None:
            raise DriverError("replay: put_back without a picked bottle")
        self._held = None
        self._held_contents = None

    def home(self) -> None:
        return None

    @property
    def holding(self) -> bool:
        return self._held is not None

    @property
    def layout(self) -> Layout | None:
        return self._layout


def _nearest(layout: Layout, target: Target, cls: str) -> SceneObject:
    objs = [o for o in layout.objects if o.cls == cls]
    if cls == BOTTLE:
        objs = [o for o in objs if o.in_bowl is None]
    if target.object_id is not None:
        for o in objs:
            if o.id == target.object_id:
                return o
    if not objs:
        raise DriverError(f"replay: no {cls} in the scene")
    if target.pixel is not None:
        u, v = target.pixel
        d = [np.hypot(o.centre[0] - u, o.centre[1] - v) for o in objs]
    elif target.position is not None:
        d = [float(np.linalg.norm(np.subtract(o.position[:2], target.position[:2]))) for o in objs]
    else:
        raise DriverError(f"replay: target names no {cls}")
    return objs[int(np.argmin(d))]
