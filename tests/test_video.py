"""corpus.video: sparse and batch decoding equal to reading every frame, the policy's image size whatever the
clip's, and clear errors for unreadable files."""

import cv2
import numpy as np
import pytest

from lapdrake.contract import IMAGE_HEIGHT, IMAGE_WIDTH
from lapdrake.corpus.video import VideoFrames, VideoInfo, downscale_bgr_to_rgb, open_frames, write_mp4

SIZE = (IMAGE_WIDTH, IMAGE_HEIGHT)
N_FRAMES = 24


def moving_frames(n, width, height, seed=0):
    """RGB frames with a texture moving 5 px per frame: every index looks different."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.integers(0, 255, (max(2, height // 4), max(2, width // 4), 3), dtype=np.uint8),
                      (width, height), interpolation=cv2.INTER_LINEAR)
    return [np.roll(base, 5 * i, axis=1) for i in range(n)]


def old_way(path, size):
    """Every frame decoded, converted to RGB, then resized (what VideoFrames did before)."""
    capture = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        out.append(cv2.resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size, interpolation=cv2.INTER_AREA))
    capture.release()
    return out


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A 200×150 (4:3, not 16:9) clip at 30 fps and its frames read the old way."""
    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    assert write_mp4(path, moving_frames(N_FRAMES, 200, 150), fps=30.0) == N_FRAMES
    return path, old_way(path, SIZE)


def test_check_reports_the_container(clip):
    path, _ = clip
    video = VideoFrames(path, SIZE)
    info = video.check()
    assert info == VideoInfo(path, 200, 150, 30.0, N_FRAMES)
    assert info.duration_s == pytest.approx(N_FRAMES / 30.0)
    assert len(video) == N_FRAMES and video.fps == 30.0
    video.close()


@pytest.mark.parametrize("indices", [
    list(range(N_FRAMES)),  # sequential
    list(range(0, N_FRAMES, 6)),  # the export's 10 Hz of a 60 fps clip
    list(range(2, N_FRAMES, 3)),  # 10 Hz of a 30 fps clip, not from 0
    [0, 0, 1, 1, 7, 7, N_FRAMES - 1],  # repeats are memoised
])
def test_forward_reads_equal_reading_every_frame(clip, indices):
    path, reference = clip
    video = VideoFrames(path, SIZE)
    got = list(video.frames(indices))
    video.close()
    assert len(got) == len(indices)
    for i, rgb in zip(indices, got):
        np.testing.assert_array_equal(rgb, reference[i], err_msg=f"frame {i}")


def test_seeks_back_and_far_ahead_land_on_the_frame_asked_for(clip, monkeypatch):
    path, reference = clip
    monkeypatch.setattr(VideoFrames, "_SEEK_AHEAD", 2)  # make jumps of 3+ frames seek
    video = VideoFrames(path, SIZE)
    indices = [20, 3, 17, 0, 9, 23, 1]
    for i, rgb in zip(indices, video.frames(indices)):
        errors = [np.abs(rgb.astype(int) - ref).mean() for ref in reference]
        assert int(np.argmin(errors)) == i and errors[i] < 1.0, f"frame {i}: mean |error| {errors[i]:.2f}"
    video.close()


def test_frames_passed_over_are_grabbed_not_retrieved(clip):
    path, _ = clip
    video = VideoFrames(path, SIZE)
    len(video)

    class Counting:
        def __init__(self, capture):
            self.capture, self.grabs, self.retrieves = capture, 0, 0

        def grab(self):
            self.grabs += 1
            return self.capture.grab()

        def retrieve(self):
            self.retrieves += 1
            return self.capture.retrieve()

        def __getattr__(self, name):
            return getattr(self.capture, name)

    counting = video._capture = Counting(video._capture)
    wanted = list(range(0, N_FRAMES, 6))
    assert all(f is not None for f in video.frames(wanted))
    assert counting.retrieves == len(wanted)
    assert counting.grabs == wanted[-1] + 1
    video.close()


@pytest.mark.parametrize("width, height", [(200, 150), (1280, 720), (96, 64), (320, 192)])
def test_output_is_the_policy_image_whatever_the_input_size(tmp_path, width, height):
    path = tmp_path / f"{width}x{height}.mp4"
    write_mp4(path, moving_frames(3, width, height), fps=30.0)
    video = open_frames(path, SIZE)
    rgb = video.frame(2)
    video.close()
    assert rgb.shape == (IMAGE_HEIGHT, IMAGE_WIDTH, 3) and rgb.dtype == np.uint8 and rgb.flags.c_contiguous
    unsized = VideoFrames(path)
    assert unsized.frame(0).shape == (height, width, 3)
    unsized.close()


def test_frames_are_rgb(tmp_path):
    red = np.zeros((64, 96, 3), np.uint8)
    red[..., 0] = 255
    path = tmp_path / "red.mp4"
    write_mp4(path, [red] * 3, fps=30.0)
    rgb = VideoFrames(path, SIZE).frame(1)
    assert rgb[..., 0].mean() > 200 and rgb[..., 1].mean() < 60 and rgb[..., 2].mean() < 60


def test_resize_before_conversion_is_exactly_the_contract_resize():
    from lapdrake.learning.dataset import resize_rgb
    bgr = moving_frames(1, 384, 216, seed=3)[0]
    expected = resize_rgb(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), IMAGE_HEIGHT, IMAGE_WIDTH)
    np.testing.assert_array_equal(downscale_bgr_to_rgb(bgr, SIZE), expected)


def test_index_past_the_end_is_none(clip):
    path, _ = clip
    video = VideoFrames(path, SIZE)
    assert video.frame(N_FRAMES) is None and video.frame(N_FRAMES + 100) is None and video.frame(-1) is None
    assert list(video.frames([N_FRAMES - 1, N_FRAMES]))[1] is None
    assert video.frame(0) is not None  # still usable after reading past the end
    video.close()


def _mdat(data: bytes) -> tuple[int, int]:
    """(offset, size) of the top-level mdat box of an mp4."""
    offset = 0
    while offset + 8 <= len(data):
        size = int.from_bytes(data[offset:offset + 4], "big")
        if data[offset + 4:offset + 8] == b"mdat":
            return offset, size
        offset += size
    raise AssertionError("no mdat box")


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "missing"])
def test_unreadable_file_raises_naming_it(clip, tmp_path, damage):
    data = clip[0].read_bytes()
    path = tmp_path / f"{damage}.mp4"
    if damage == "truncated":  # the recorder stopped: the index (moov, written last) is lost
        path.write_bytes(data[:len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(np.random.default_rng(0).integers(0, 255, 4096, dtype=np.uint8).tobytes())
    elif damage == "empty":
        path.write_bytes(b"")
    for call in (lambda v: v.check(), lambda v: v.frame(0), len):
        with pytest.raises(OSError, match=f"cannot open video .*{damage}.mp4"):
            call(VideoFrames(path, SIZE))


def test_damaged_stream_behind_an_intact_header_raises_naming_file_and_frame(clip, tmp_path):
    data = bytearray(clip[0].read_bytes())
    offset, size = _mdat(bytes(data))
    data[offset + size // 2:offset + size] = bytes(size - size // 2)  # zero the second half of the frames
    path = tmp_path / "damaged.mp4"
    path.write_bytes(bytes(data))
    video = VideoFrames(path, SIZE)
    assert len(video) == N_FRAMES  # the header still lists every frame
    with pytest.raises(OSError, match=r"damaged.mp4: frame \d+ of 24 cannot be decoded"):
        video.check()
    with pytest.raises(OSError, match="damaged.mp4"):
        list(VideoFrames(path, SIZE).frames(range(N_FRAMES)))
    assert VideoFrames(path, SIZE).frame(0).shape == (IMAGE_HEIGHT, IMAGE_WIDTH, 3)


def test_mcap_frames_batch_like_video_frames(tmp_path):
    from lapdrake.corpus.mcap_episode import write_mcap_episode
    from lapdrake.corpus.synthetic import make_episode, synthetic_frames
    episode = make_episode("invivo", duration_s=0.5, seed=1)[0]
    n = len(episode.frame_times_s)
    recording = write_mcap_episode(tmp_path / "ep.mcap", episode, video_frames=list(synthetic_frames(n, 48, 80)))
    frames = open_frames(recording, SIZE)
    got = list(frames.frames([0, n - 1, n]))
    assert got[2] is None
    for rgb in got[:2]:
        assert rgb.shape == (IMAGE_HEIGHT, IMAGE_WIDTH, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(got[0], open_frames(recording, SIZE).frame(0))
