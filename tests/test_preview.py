"""``volskin preview`` writes a real PNG of the chosen frame, and refuses frames not baked."""

from __future__ import annotations

from conftest import SAMPLES


def test_preview_png(tmp_path, cli):
    out = tmp_path / "preview.png"
    result = cli("preview", SAMPLES / "elbow.usda", "--frame", "24", "--out", out)
    assert result.returncode == 0, result.stderr
    data = out.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 20_000


def test_preview_of_a_frame_that_is_not_baked(tmp_path, cli):
    out = tmp_path / "preview.png"
    result = cli("preview", SAMPLES / "elbow.usda", "--frame", "99", "--out", out)
    assert result.returncode == 65
    assert "frame 99 is not baked" in result.stderr
    assert not out.exists()
