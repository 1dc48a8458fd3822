"""Fine-tuning the grounding network from a trained one (``train-grounding --init-from``) and
choosing which pictures to label first (``export --prelabel --select K``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.errors import UsageError
from avgcli.grounding.finetune import check_fits, grow_vocab, remap_classes
from avgcli.grounding.model import GroundingConfig, GroundingNet
from avgcli.grounding.vocab import Vocab
from avgcli.manifest.io import Dataset
from avgcli.pipeline.export import detection_entropy
from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

from .helpers import cli_json, one_error_line, toy_scenes

runner = CliRunner()
CLASSES = ["bottle", "bowl", "banana", "cup"]


def _net(vocab: int = 12, classes: list[str] = CLASSES) -> GroundingNet:
    torch.manual_seed(0)
    cfg = GroundingConfig(vocab_size=vocab, classes=classes, anchors=[[8, 8], [16, 16]],
                          image_size=64)  # fmt: skip
    return GroundingNet(cfg).eval()


def _scores(net: GroundingNet, tokens: torch.Tensor, classes: torch.Tensor) -> torch.Tensor:
    torch.manual_seed(1)
    img = torch.rand(1, 3, 64, 64)
    boxes = torch.tensor([[[4.0, 4.0, 20.0, 30.0], [30.0, 10.0, 50.0, 40.0]]])
    with torch.no_grad():
        vis = net.visual(img)
        f_t = net.text(tokens, torch.tensor([tokens.shape[1]]))
        s, _ = net.ground(vis, f_t, torch.tensor([0]), boxes, classes)
    return torch.cat([s.flatten(), vis.raw.flatten()])


# -- the start model's weights carried over --------------------------------------------------
def test_new_words_get_embeddings_and_old_instructions_score_as_before() -> None:
    net = _net()
    words = ["<pad>", "<unk>", *[f"w{c}" for c in "abcdefghij"]]
    vocab = Vocab(words)
    state = net.state_dict()
    cfg, grown, new_state, added = grow_vocab(net.cfg, vocab, state, ["wd zebra we aardvark"])
    assert added == ["aardvark", "zebra"] and cfg.vocab_size == 14
    assert grown.words[:12] == words and grown.encode("zebra") == [13]
    big = GroundingNet(cfg).eval()
    big.load_state_dict(new_state)
    tokens = torch.tensor([[5, 6, 7]])
    classes = torch.tensor([[0, 1]])
    assert torch.allclose(_scores(net, tokens, classes), _scores(big, tokens, classes), atol=1e-5)
    # a new word enters the network (its GRU input column is there, zero at the start)
    assert big.language.gru.weight_ih_l0.shape[1] == 14
    _, _, same, none = grow_vocab(net.cfg, vocab, state, ["wb wc"])
    assert none == [] and same is state


def test_clutter_classes_are_remapped_and_bottle_and_bowl_keep_their_outputs() -> None:
    net = _net()
    new = ["bottle", "bowl", "can", "cup"]  # banana dropped, can added
    cfg, state, changed = remap_classes(net.cfg, net.state_dict(), new)
    assert changed == {"added": ["can"], "dropped": ["banana"]} and cfg.classes == new
    other = GroundingNet(cfg).eval()
    other.load_state_dict(state)
    w_old = net.state_dict()["head.out.weight"].reshape(2, 5 + 4, -1)
    w_new = state["head.out.weight"].reshape(2, 5 + 4, -1)
    assert torch.equal(w_new[:, :7], w_old[:, :7])  # box, objectness, bottle, bowl
    assert torch.equal(w_new[:, 8], w_old[:, 8])  # cup kept its row
    assert torch.allclose(w_new[:, 7], w_old[:, 7:9].mean(1))  # can: the clutter mean
    # a bottle and a bowl score exactly as before
    tok, cls = torch.tensor([[3, 4]]), torch.tensor([[0, 1]])
    s_old, s_new = _scores(net, tok, cls), _scores(other, tok, cls)
    assert torch.allclose(s_old[:4], s_new[:4], atol=1e-5)


def test_a_model_of_another_size_or_without_bottle_and_bowl_is_refused() -> None:
    net = _net()
    with pytest.raises(UsageError, match="input size 64 px vs the data set's 128 px"):
        check_fits(net.cfg, CLASSES, 128, Path("m"))
    with pytest.raises(UsageError, match="not bottle and bowl"):
        check_fits(net.cfg, ["bowl", "bottle", "cup"], 64, Path("m"))
    check_fits(net.cfg, ["bottle", "bowl", "can"], 64, Path("m"))  # clutter may differ


# -- the command -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return toy_scenes(tmp_path_factory.mktemp("ft_toy"), {"train": 3, "val": 1, "test": 1})


@pytest.fixture(scope="module")
def start(toy: Dataset) -> Path:
    cfg = TrainGroundingConfig(dataset=toy.root, epochs=1, seed=0, images_per_step=8)
    return Path(run_train_grounding(cfg)["model_dir"])


def test_init_from_starts_from_the_given_weights(toy: Dataset, start: Path, tmp_path: Path) -> None:
    ds = tmp_path / "ds"
    shutil.copytree(toy.root, ds)
    # zero learning rate: the fine-tuned weights are the start model's (batch norm stats aside)
    r = runner.invoke(app, ["train-grounding", "-d", str(ds), "--init-from", str(start),
                            "--epochs", "1", "--out", "ft0", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    cfg = TrainGroundingConfig(dataset=ds, init_from=start, epochs=1, lr=0.0, out="frozen")
    out = run_train_grounding(cfg)
    a = torch.load(start / "weights.pt", weights_only=True)
    b = torch.load(Path(out["model_dir"]) / "weights.pt", weights_only=True)
    learnt = [k for k in a if "running" not in k and "num_batches" not in k]
    assert all(torch.equal(a[k], b[k]) for k in learnt)
    info = json.loads((Path(out["model_dir"]) / "train.json").read_text())["settings"]
    assert info["init_from"] == str(start.resolve()) and info["lr"] == 0.0
    # the default: the few-example schedule, counted in steps
    info = json.loads((ds / "models" / "ft0" / "train.json").read_text())["settings"]
    assert info["lr"] == 1e-3 and info["init_from"] == str(start.resolve())


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--init-from", "/nonexistent/model"], "no such folder"),
        (["--freeze", "backbone"], "goes with --init-from"),
        (["--init-from", "AUDIO"], "an audio model"),
        (["--init-from", "EMPTY"], "not a model folder"),
        (["--init-from", "START", "--freeze", "head"], "--freeze 'head'"),
        (["--init-from", "START", "--full"], "drop --full"),
    ],
)
def test_init_from_refusals(
    toy: Dataset, start: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    audio = tmp_path / "audio"
    audio.mkdir()
    (audio / "config.json").write_text(json.dumps({"kind": "audio", "classes": ["a"]}))
    (audio / "weights.pt").write_bytes(b"")
    (tmp_path / "empty").mkdir()
    subst = {"AUDIO": str(audio), "EMPTY": str(tmp_path / "empty"), "START": str(start)}
    before = sorted(p.name for p in (toy.root / "models").iterdir())
    r = runner.invoke(
        app, ["train-grounding", "-d", str(toy.root), *[subst.get(x, x) for x in args]]
    )
    assert r.exit_code != 0
    assert needle in one_error_line(r.output)
    assert sorted(p.name for p in (toy.root / "models").iterdir()) == before  # nothing written


# -- which pictures to label first -----------------------------------------------------------
def test_detection_entropy_ranks_half_believed_boxes_first() -> None:
    sure = np.array([0.99, 0.98, 0.01])
    unsure = np.array([0.5, 0.6, 0.99])
    assert detection_entropy(unsure) > detection_entropy(sure)
    assert detection_entropy(np.array([0.5])) == pytest.approx(1.0)
    assert detection_entropy(np.array([0.01, 0.02])) == 0.0  # below the floor: background


def test_export_select_writes_the_least_sure_scenes(
    toy: Dataset, start: Path, tmp_path: Path
) -> None:
    d = str(toy.root)
    r = runner.invoke(app, ["export", "-d", d, "--out", str(tmp_path / "a"), "--prelabel",
                            "--select", "4", "--model", str(start), "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)
    assert res["images"] == 4 and res["selection"]["selected"] == 4
    assert res["selection"]["selected_mean"] >= res["selection"]["all_mean"]
    names = sorted(p.name for p in (tmp_path / "a" / "images").iterdir())
    assert len(names) == 4
    n = res["selection"]["of"]
    for args, needle in [
        (["--select", str(n + 1), "--prelabel"], f"has {n} recorded scenes"),
        (["--select", "2"], "add --prelabel"),
        (["--select", "0", "--prelabel"], "choose 1.."),
    ]:
        r = runner.invoke(app, ["export", "-d", d, "--out", str(tmp_path / "b"), *args])
        assert r.exit_code != 0 and needle in one_error_line(r.output)
        assert not (tmp_path / "b").exists()
