"""Motion a person can watch: reports.animate renders GIFs of the logged samples (frame count, size, stop)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from reports.animate import animate, main, samples_clips


def _samples() -> dict[str, np.ndarray]:
    """What a run logs (``eval_samples.npz``'s ``show_*`` keys): 2 labels x 2 samples, a 2-step sequence."""
    gen = np.random.default_rng(0)
    t_his, horizon, d = 3, 5, 72
    return {"actions": np.array(["walk", "squat"]), "t_his": np.array(t_his), "show_history_action": np.array(1),
            "show_history": 0.1 * gen.standard_normal((t_his, d)),
            "show_samples": 0.1 * gen.standard_normal((2, 2, horizon, d)),
            "show_lengths": np.array([[4, 5], [3, 2]]),
            "show_chain": 0.1 * gen.standard_normal((2, 1, horizon, d)),
            "show_chain_lengths": np.array([[4], [2]]), "show_chain_labels": np.array([1, 0])}


def _frames(path: Path) -> tuple[int, tuple[int, int]]:
    with Image.open(path) as im:
        return im.n_frames, im.size


def test_gifs_have_one_frame_per_pose_and_the_figure_size(tmp_path: Path) -> None:
    a = _samples()
    paths = animate(a, tmp_path, None, fps=10)
    assert [p.name for p in paths] == ["samples_squat.gif", "sequence.gif"]
    # history (3) + the longest future of 'squat' (3); the 2-frame sample is frozen at its stop
    assert _frames(paths[0]) == (3 + 3, (2 * 2 * 80, 3 * 80))
    assert _frames(paths[1]) == (3 + 4 + 2, (int(3.5 * 80), int(3.5 * 80)))
    clips, n = samples_clips(a, 1)
    assert n == 6 and [c["stop"] for c in clips] == [5, 4]
    assert np.array_equal(clips[1]["frames"][5], clips[1]["frames"][4])  # frozen after its stop
    assert clips[0]["colours"][2] != clips[0]["colours"][3]  # history, then future


def test_cli_on_a_run_directory_and_bad_input(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    np.savez(run_dir / "eval_samples.npz", **_samples())
    assert main([str(run_dir), "--out", str(tmp_path / "out"), "--label", "walk", "--fps", "5"]) == 0
    assert _frames(tmp_path / "out" / "samples_walk.gif")[0] == 3 + 5
    assert main([str(run_dir), "--out", str(tmp_path / "out"), "--label", "fly"]) == 1
    assert main([str(tmp_path / "nowhere.npz"), "--out", str(tmp_path / "out")]) == 1
