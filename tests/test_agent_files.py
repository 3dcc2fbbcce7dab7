"""Agent files you can trust: every corrupted or tampered file raises the one ValueError
``"<path>: not a valid oacmab agent file: <why>"``, and older formats load."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from oacmab import PSDA, Agent, Runnalls
from oacmab.agent.agent import agent_checksum
from oacmab.policy import UCB1, ThompsonSampling


def _saved(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    agent = Agent(rng.random((3, 2)), 3, 0, ThompsonSampling(), PSDA(0.2), Runnalls(4))
    for _ in range(8):
        site = agent.select(rng)
        agent.observe(site, int(rng.integers(3)))
        agent.report(site, int(rng.integers(3)))
    return agent.save(tmp_path / "agent.npz")


def _entries(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: np.array(data[k]) for k in data.files}


def _rewrite(
    path: Path, change: Callable[[dict[str, np.ndarray]], None], resign: bool = True
) -> None:
    """Change the file's entries; ``resign`` recomputes its checksum, as a deliberate tamperer
    would, so that the validation behind the checksum is what is tested."""
    entries = _entries(path)
    change(entries)
    if resign and "checksum" in entries:
        entries["checksum"] = np.array(agent_checksum(entries))
    buffer = io.BytesIO()
    np.savez(buffer, **entries)
    path.write_bytes(buffer.getvalue())


def _meta(change: Callable[[dict], None]) -> Callable[[dict[str, np.ndarray]], None]:
    def apply(entries: dict[str, np.ndarray]) -> None:
        meta = json.loads(str(entries["meta"]))
        change(meta)
        entries["meta"] = np.array(json.dumps(meta))

    return apply


def _set(key: str, value: object) -> Callable[[dict[str, np.ndarray]], None]:
    def apply(entries: dict[str, np.ndarray]) -> None:
        entries[key] = np.asarray(value)

    return apply


def _scale(key: str, factor: float) -> Callable[[dict[str, np.ndarray]], None]:
    def apply(entries: dict[str, np.ndarray]) -> None:
        entries[key] = entries[key] * factor

    return apply


def _nan(key: str) -> Callable[[dict[str, np.ndarray]], None]:
    def apply(entries: dict[str, np.ndarray]) -> None:
        arr = entries[key].astype(float)
        arr.flat[0] = np.nan
        entries[key] = arr

    return apply


def _drop(key: str) -> Callable[[dict[str, np.ndarray]], None]:
    def apply(entries: dict[str, np.ndarray]) -> None:
        del entries[key]

    return apply


def _asymmetric(entries: dict[str, np.ndarray]) -> None:
    covs = entries["covs_0"].copy()
    covs[0, 0, 1] += 1.0
    entries["covs_0"] = covs


def _not_spd(entries: dict[str, np.ndarray]) -> None:
    covs = entries["covs_1"].copy()
    covs[0] = -np.eye(covs.shape[1])
    entries["covs_1"] = covs


TAMPERED = {
    "weights sum to 10": (_scale("weights_0", 10.0), "weights"),
    "NaN covariance": (_nan("covs_2"), "non-finite"),
    "NaN mean": (_nan("means_0"), "non-finite"),
    "asymmetric covariance": (_asymmetric, "symmetric"),
    "covariance not positive definite": (_not_spd, "positive definite"),
    "wrong covariance shape": (_set("covs_0", np.eye(6)), "covs_0"),
    "missing belief": (_drop("means_1"), "means_1"),
    "missing meta": (_drop("meta"), "meta"),
    "negative counts": (_set("counts", [-1.0, 0.0, 0.0]), "counts"),
    "successes above counts": (lambda e: e.update(successes=e["counts"] + 1.0), "successes"),
    "counts of the wrong length": (_set("counts", [1.0, 2.0]), "counts"),
    "string contexts": (_set("contexts", np.array([["a", "b"]] * 3)), "contexts"),
    "unknown format": (_meta(lambda m: m.update(format="oacmab-agent/99")), "oacmab-agent/99"),
    "unknown policy": (_meta(lambda m: m["policy"].update(name="greedy")), "greedy"),
    "bad policy parameter": (_meta(lambda m: m["policy"]["params"].update(c=1)), "c"),
    "bad fusion parameter": (_meta(lambda m: m["fusion"]["params"].update(fp_rate=2.0)), "fp_rate"),
    "bad reducer parameter": (
        _meta(lambda m: m["reducer"]["params"].update(max_components=0)),
        "max_components",
    ),
    "preferred label out of range": (_meta(lambda m: m.update(preferred_label=7)), "label"),
    "negative n_steps": (_meta(lambda m: m.update(n_steps=-3)), "n_steps"),
    "meta not an object": (_set("meta", json.dumps([1, 2])), "JSON object"),
}


@pytest.mark.parametrize("case", list(TAMPERED))
def test_a_tampered_file_raises_the_one_value_error(case: str, tmp_path: Path) -> None:
    path = _saved(tmp_path)
    change, why = TAMPERED[case]
    _rewrite(path, change)
    with pytest.raises(ValueError, match=r"not a valid oacmab agent file") as info:
        Agent.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: not a valid oacmab agent file: ")
    assert why in message
    assert "\n" not in message


CORRUPT = {
    "empty file": lambda p: p.write_bytes(b""),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),
    "not a zip": lambda p: p.write_bytes(b"hello, lander\n" * 10),
    "a JSON file": lambda p: p.write_text(json.dumps({"format": "oacmab-agent/2"})),
    "a flipped byte in a covariance": lambda p: p.write_bytes(_flip(p)),
    "zip without arrays": lambda p: _empty_zip(p),
}


def _flip(path: Path) -> bytes:
    """The file's bytes with one byte flipped inside the stored data of ``covs_0``."""
    data = bytearray(path.read_bytes())
    stored = _entries(path)["covs_0"].tobytes()
    at = bytes(data).index(stored) + len(stored) // 2
    data[at] ^= 0xFF
    return bytes(data)


def _empty_zip(path: Path) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("readme.txt", "no arrays here")


@pytest.mark.parametrize("case", list(CORRUPT))
def test_a_corrupted_file_raises_the_one_value_error(case: str, tmp_path: Path) -> None:
    path = _saved(tmp_path)
    CORRUPT[case](path)
    with pytest.raises(ValueError, match=r"^.*agent\.npz: not a valid oacmab agent file: ") as info:
        Agent.load(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("key", ["weights_1", "means_0", "covs_2", "counts", "meta"])
def test_a_changed_value_without_a_new_checksum_is_caught(key: str, tmp_path: Path) -> None:
    """A one-bit flip in any array, or in the meta, is caught by the checksum."""
    path = _saved(tmp_path)

    def flip(entries: dict[str, np.ndarray]) -> None:
        if key == "meta":
            entries[key] = np.array(str(entries[key]).replace('"n_steps": 8', '"n_steps": 9'))
            return
        arr = entries[key].copy()
        arr.view(np.uint8).flat[3] ^= 0x01  # one bit of the first number
        entries[key] = arr

    _rewrite(path, flip, resign=False)
    with pytest.raises(ValueError, match="checksum"):
        Agent.load(path)


def test_a_missing_file_is_an_os_error_not_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        Agent.load(tmp_path / "nope.npz")


def test_expected_dimensions_are_checked(tmp_path: Path) -> None:
    path = _saved(tmp_path)
    Agent.load(path, n_sites=3, n_context=2, n_labels=3)
    for kwargs, why in [
        ({"n_sites": 4}, "n_sites = 3, expected 4"),
        ({"n_context": 3}, "n_context = 2, expected 3"),
        ({"n_labels": 5}, "n_labels = 3, expected 5"),
    ]:
        with pytest.raises(ValueError, match=why):
            Agent.load(path, **kwargs)


def test_a_format_1_file_loads_with_the_same_beliefs_and_components(tmp_path: Path) -> None:
    """Files written before components existed (policy, fusion and reduction by name)."""
    path = _saved(tmp_path)
    agent = Agent.load(path)
    entries = _entries(path)
    entries["meta"] = np.array(
        json.dumps(
            {
                "format": "oacmab-agent/1",
                "n_labels": 3,
                "preferred_label": 0,
                "policy": "ucb",
                "policy_params": {"c": 0.5},
                "fusion": "psda",
                "fp_rate": 0.2,
                "reduction": "runnalls",
                "max_components": 4,
                "preference_epsilon": 0.01,
                "n_steps": agent.n_steps,
            }
        )
    )
    old = tmp_path / "old.npz"
    buffer = io.BytesIO()
    np.savez(buffer, **entries)
    old.write_bytes(buffer.getvalue())
    loaded = Agent.load(old)
    assert (loaded.policy, loaded.fusion, loaded.reducer) == (UCB1(0.5), PSDA(0.2), Runnalls(4))
    for a, b in zip(agent.beliefs, loaded.beliefs, strict=True):
        assert a == b
    assert loaded.n_steps == agent.n_steps


def test_save_replaces_the_file_whole(tmp_path: Path) -> None:
    """A save leaves no temporary behind and an existing file is replaced, never truncated."""
    path = _saved(tmp_path)
    before = path.read_bytes()
    agent = Agent.load(path)
    agent.observe(0, 1)
    agent.save(path)
    assert path.read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agent.npz"]
    assert Agent.load(path).n_steps == agent.n_steps
