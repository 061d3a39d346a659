"""Parser validation, window counts on the real files, split disjointness, batching (on the
synthetic tree unless a test says real data)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.data.datamodule import SceneDataset, collate_scenes
from calibration.data.download import download, pinned_sums
from calibration.data.splits import build_split, temporal_parts
from calibration.data.tracks import DataFileError, read_tracks
from calibration.data.windows import build_windows


def write(tmp_path, text: str):
    path = tmp_path / "scene.txt"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "line", "phrase"),
    [
        ("10\t1\t0.0\t0.0\n20\t1\t0.5\n", 2, "expected 4 columns"),
        ("10\t1\t0.0\t0.0\n20\t1\tabc\t0.0\n", 2, "not a number"),
        ("10\t1\t0.0\t0.0\n\n20\t1\tnan\t0.0\n", 3, "non-finite"),
        ("10\t1\t0.0\t0.0\n10\t1\t1.0\t0.0\n", 2, "appears twice"),
    ],
)
def test_parser_names_file_and_line(tmp_path, text, line, phrase):
    path = write(tmp_path, text)
    with pytest.raises(DataFileError, match=phrase) as err:
        read_tracks(path)
    assert f"{path}:{line}:" in str(err.value)


def test_parser_missing_file_says_how_to_fix(tmp_path):
    with pytest.raises(DataFileError, match="CALIBRATION_DATA"):
        read_tracks(tmp_path / "nope.txt")


def test_windows_need_all_twenty_frames_and_two_pedestrians():
    frames = np.arange(0, 250, 10.0)  # 25 frames → 6 window starts
    rows = [(f, 1, f, 0.0) for f in frames]  # present throughout
    rows += [(f, 2, f, 1.0) for f in frames[:21]]  # present for starts 0, 1 only
    rows += [(f, 3, f, 2.0) for f in frames if f != 100]  # a gap: never counts
    scenes = build_windows(np.array(rows), "toy")
    assert scenes.start_frames.tolist() == [0, 10]
    assert scenes.ptr.tolist() == [0, 2, 4]
    positions, ids = scenes.scene(1)
    assert ids.tolist() == [1, 2]
    np.testing.assert_allclose(positions[0, :, 0], frames[1:21])


# Counts of the Social-STGCNN loader on the whole files (reference/social_stgcnn/README.md).
@pytest.mark.parametrize(
    ("dataset", "windows", "sequences"),
    [
        ("eth", 70, 181),
        ("hotel", 301, 1053),
        ("univ", 947, 24334),
        ("zara1", 602, 2253),
        ("zara2", 921, 5833),
    ],
)
def test_leave_one_out_test_windows_match_reference_counts(real_data, dataset, windows, sequences):
    test = build_split(real_data, dataset, "leave_one_out")["test"]
    assert (len(test), test.num_sequences) == (windows, sequences)


@pytest.mark.parametrize("dataset", ["eth", "hotel", "univ", "zara"])
def test_in_distribution_parts_are_disjoint_in_time(data_dir, dataset):
    parts = build_split(data_dir, dataset, "in_distribution")
    for source in np.unique(parts["test"].sources):
        spans = {}
        for name, scenes in parts.items():
            starts = scenes.start_frames[scenes.sources == source]
            if len(starts):
                step = 10
                spans[name] = (starts.min(), starts.max() + 19 * step)
        order = [spans[p] for p in ("train", "val", "test") if p in spans]
        for (_, end), (begin, _) in zip(order, order[1:], strict=False):
            assert end < begin, f"{source}: windows cross a cut"


def test_temporal_cut_fractions(data_dir):
    tracks = read_tracks(data_dir / "all_data" / "crowds_zara01.txt")
    parts = temporal_parts(tracks, cut=0.7, val_share=0.1)
    frames = {k: np.unique(v[:, 0]) for k, v in parts.items()}
    n = len(np.unique(tracks[:, 0]))
    assert len(frames["test"]) == n - round(0.7 * n)
    assert abs(len(frames["val"]) - 0.1 * round(0.7 * n)) <= 1
    assert frames["train"].max() < frames["val"].min() <= frames["val"].max() < frames["test"].min()
    assert sum(len(v) for v in parts.values()) == len(tracks)


def test_leave_one_out_never_trains_on_the_held_out_scenes(data_dir):
    parts = build_split(data_dir, "univ", "leave_one_out", use_extras=True)
    train_sources = set(parts["train"].sources)
    assert not train_sources & {"students001", "students003"}
    assert {"uni_examples", "crowds_zara03", "biwi_eth"} <= train_sources


def test_unknown_names_are_refused(data_dir):
    with pytest.raises(ValueError, match="unknown dataset 'mars'"):
        build_split(data_dir, "mars")
    with pytest.raises(ValueError, match="unknown split"):
        build_split(data_dir, "eth", "random")
    with pytest.raises(DataFileError, match="does not exist"):
        build_split(data_dir / "missing", "eth")


def test_batches_pad_whole_scenes(data_dir):
    scenes = build_split(data_dir, "zara", "in_distribution")["test"]
    dataset = SceneDataset(scenes)
    batch = collate_scenes([dataset[i] for i in range(8)])
    sizes = np.diff(scenes.ptr[:9])
    assert batch.obs.shape == (8, sizes.max(), 8, 2) and batch.fut.shape[2] == 12
    assert batch.mask.sum(1).tolist() == sizes.tolist()
    assert (batch.ped_ids[~batch.mask] == -1).all()


def test_download_from_a_folder_verifies_every_file(real_data, tmp_path):
    download(str(real_data), tmp_path)  # the sums are pinned to the real files
    assert all((tmp_path / name).is_file() for name in pinned_sums())
    (tmp_path / "all_data" / "biwi_eth.txt").write_text("tampered\n")
    bad_source = tmp_path / "bad"
    (bad_source / "all_data").mkdir(parents=True)
    (bad_source / "all_data" / "biwi_eth.txt").write_text("tampered\n")
    with pytest.raises(SystemExit, match="SHA-256"):
        download(str(bad_source), tmp_path)


def test_size_buckets_cover_every_scene_once_and_cut_padding(data_dir):
    from calibration.data.datamodule import SizeBucketSampler

    scenes = build_split(data_dir, "univ", "in_distribution")["train"]
    sizes = np.diff(scenes.ptr)
    sampler = SizeBucketSampler(sizes, 16, shuffle=True, seed=0)
    sampler.set_epoch(3)
    batches = list(sampler)
    assert sorted(i for b in batches for i in b) == list(range(len(sizes)))
    sampler.set_epoch(3)
    assert list(sampler) == batches  # same epoch, same batches (resumable)
    padded = sum(len(b) * sizes[b].max() for b in batches)
    rng = np.random.default_rng(0).permutation(len(sizes))
    random_padded = sum(
        len(rng[i : i + 16]) * sizes[rng[i : i + 16]].max() for i in range(0, len(rng), 16)
    )
    assert padded < 0.8 * random_padded


def test_whole_epoch_buckets_pad_least(real_data):
    """``pool=None`` sorts the whole epoch: every scene once, less padding of N² than pools
    of 20 batches, still reshuffled per epoch; a pool < 1 is refused."""
    from calibration.data.datamodule import SizeBucketSampler

    sizes = np.diff(build_split(real_data, "hotel", "leave_one_out")["train"].ptr)

    def cost(pool, epoch=0):
        sampler = SizeBucketSampler(sizes, 32, shuffle=True, seed=0, pool=pool)
        sampler.set_epoch(epoch)
        batches = list(sampler)
        assert sorted(i for b in batches for i in b) == list(range(len(sizes)))
        return sum(len(b) * sizes[b].max() ** 2 for b in batches), batches

    whole, batches = cost(None)
    assert whole < 0.9 * cost(20)[0] and whole < 1.1 * (sizes**2).sum()
    assert cost(None, epoch=1)[1] != batches
    with pytest.raises(ValueError, match="bucket_pool must be"):
        SizeBucketSampler(sizes, 32, shuffle=True, pool=0)


def test_the_loader_reshuffles_every_epoch_as_lightning_sets_it(data_dir):
    """Lightning's own epoch setter reaches the sampler: a new order each epoch, every scene
    once, and the same order again for the same epoch (a resumed run)."""
    from lightning.fabric.utilities.data import _set_sampler_epoch

    from calibration.data.datamodule import scene_loader

    scenes = build_split(data_dir, "zara", "in_distribution")["train"]
    loader = scene_loader(scenes, 4, shuffle=True, seed=0)

    def order(epoch: int) -> list[list[int]]:
        _set_sampler_epoch(loader, epoch)
        return [batch.scene_index.tolist() for batch in loader]

    first = order(0)
    assert len(first) == len(loader) and sorted(sum(first, [])) == list(range(len(scenes)))
    assert order(1) != first and order(0) == first
