"""Frame store: uint8 colour and uint16 depth decoded exactly, in memory or mapped from disk."""

import numpy as np
import pytest
import torch

from ddnerf.data import RoomConfig, generate_room, load_replica
from ddnerf.data.frames import EncodedFrames, FrameBuffer
from ddnerf.data.stream import RGBDBatcher


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate_room(tmp_path_factory.mktemp("room") / "room",
                         RoomConfig(resolution=16, frames=4))


@pytest.mark.parametrize("downscale", [1, 2])
@pytest.mark.parametrize("on_disk", [False, True])
def test_round_trip_is_exact(scene, tmp_path, downscale, on_disk):
    store = tmp_path / "frames" if on_disk else "memory"
    reference = load_replica(scene, downscale=downscale, hold_every=3)
    stored = load_replica(scene, downscale=downscale, hold_every=3, frame_store=store)
    for ref, got in zip(reference, stored):
        assert isinstance(got.depths, EncodedFrames) and got.depths.encoded_dtype == np.uint16
        assert got.images.encoded_dtype == np.uint8 and got.images.shape == ref.images.shape
        np.testing.assert_array_equal(np.asarray(got.depths), ref.depths)  # bit for bit
        if downscale == 1:  # 8-bit JPEG values / 255, as the float reader returns them
            np.testing.assert_array_equal(np.asarray(got.images), ref.images)
        else:  # the block mean is rounded to 8 bits
            np.testing.assert_allclose(np.asarray(got.images), ref.images, atol=0.5 / 255 + 1e-7)
        np.testing.assert_array_equal(got.depths[1], ref.depths[1])
        np.testing.assert_array_equal(got.depths[1, 2, 3], ref.depths[1, 2, 3])
        np.testing.assert_array_equal(got.depths > 0, ref.depths > 0)
        np.testing.assert_array_equal(np.asarray(got.subset([2, 0]).depths), ref.depths[[2, 0]])
        assert [d.sum() for d in got.depths] == [d.sum() for d in ref.depths]
        assert got.depths.max() == ref.depths.max()
    if on_disk:  # the files were unlinked once mapped
        assert list((tmp_path / "frames").iterdir()) == []


@pytest.mark.parametrize("on_disk", [False, True])
def test_batches_from_the_store_equal_the_precomputed_ones(scene, tmp_path, on_disk):
    reference, _ = load_replica(scene, hold_every=3)
    stored, _ = load_replica(scene, hold_every=3, frame_store=tmp_path if on_disk else "memory")
    if not on_disk:  # blank some pixels so that rows have different numbers of measured pixels
        reference.depths[:, 1, ::3] = 0.0
        stored.depths.raw[:, 1, ::3] = 0
    batches = []
    for views in (reference, stored):
        batcher = RGBDBatcher(views, 257, torch.Generator().manual_seed(3))
        batches.append([batcher.next(np.array([0, 5]), np.arange(8), 0.3), batcher.uniform()])
    for a, b in zip(*batches):
        torch.testing.assert_close(b.rgb, a.rgb, rtol=0, atol=0)
        torch.testing.assert_close(b.depth, a.depth, rtol=0, atol=0)
        torch.testing.assert_close(b.origins, a.origins, rtol=0, atol=0)
        torch.testing.assert_close(b.dirs, a.dirs, rtol=1e-6, atol=1e-6)
        assert (b.depth > 0).all()


def test_buffer_removes_its_file_on_error(tmp_path):
    with pytest.raises(ValueError, match="shape"), FrameBuffer(2, (3, 4), np.uint16, tmp_path) as b:
        b.put(0, np.ones((3, 4), np.uint16))
        b.put(1, np.ones((4, 3), np.uint16))
    assert list(tmp_path.iterdir()) == []
    with FrameBuffer(2, (3, 4), np.uint16, tmp_path) as b:
        b.put(1, np.full((3, 4), 7, np.uint16))
        b.put(0, np.full((3, 4), 2000, np.uint16))
        frames = b.finish(2, 1000.0, wide=True)
    assert list(tmp_path.iterdir()) == []
    np.testing.assert_array_equal(frames[0], np.full((3, 4), 2.0, np.float32))
    assert frames[1][0, 0] == np.float32(0.007) and len(frames.take([1, 1, 0])) == 3
    np.testing.assert_array_equal(
        frames.encoded(np.array([1, 0]), np.array([2, 0])), [[7] * 4, [2000] * 4]
    )
    assert frames.encoded(np.array([0, 1]), np.array([2, 0]), np.array([3, 1])).tolist() == [
        2000,
        7,
    ]
