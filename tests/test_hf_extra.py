"""The ``[hf]`` extra: Hugging Face ``datasets`` decodes the audio table's clips (through
torchcodec and Debian's FFmpeg 5.1 libraries) to the samples soundfile reads."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import soundfile as sf

from tests.test_audio_data import make_dataset


def _hf_datasets():  # type: ignore[no-untyped-def]
    datasets = pytest.importorskip("datasets", reason="install '.[hf]'")
    if not hasattr(datasets, "load_dataset"):  # the repo's datasets/ folder, not the library
        pytest.skip("install '.[hf]' (Hugging Face datasets is not importable)")
    try:
        import torchcodec.decoders  # noqa: F401  (loads the FFmpeg libraries)
    except Exception as e:  # ImportError, or OSError/RuntimeError without FFmpeg
        pytest.skip(
            "install '.[hf]' and FFmpeg 5.1 (apt-get install libavcodec59 libavformat59 "
            f"libavutil57 libswresample4 ...): {type(e).__name__}"
        )
    return datasets


def test_datasets_decodes_one_clip_like_soundfile(tmp_path: Path) -> None:
    datasets = _hf_datasets()
    ds = make_dataset(tmp_path, takes=2, actions=("shake",))
    path = ds.path(ds.manifest.tables["audio"].path)
    hf = datasets.load_dataset("parquet", data_files=str(path), split="train")
    clip = hf[0]["audio"]
    got = np.asarray(clip["array"] if isinstance(clip, dict) else clip.get_all_samples().data)
    rate = clip["sampling_rate"] if isinstance(clip, dict) else clip.get_all_samples().sample_rate
    raw = pq.read_table(path, columns=["audio"]).to_pylist()[0]["audio"]["bytes"]
    want, sr = sf.read(io.BytesIO(raw), dtype="float32")
    assert rate == sr == ds.manifest.audio.sample_rate
    got = got.reshape(-1)
    assert got.shape == want.shape
    assert np.max(np.abs(got - want)) < 1e-4
