"""The pictures of ``usd-shexp validate --report`` and ``usd-shexp preview``: readable labels, the error
scale's legend, and the report's section of extra pictures.

Real renders (the exact reference over a small capture, a split-sum chain,
a probe's disc light drawn for the same-lights row), composed and written
through OpenImageIO and read back.  Labels are checked through the boxes the
canvas records from OpenImageIO's own text measure.
"""

from __future__ import annotations

import html
import json

import numpy as np
import OpenImageIO as oiio
import pytest

from test_preview import assert_readable, make_probe, read_png, sky
from usd_shexp.baselines.splitsum import SplitSum
from usd_shexp.qa import preview, protocol as qa
from usd_shexp.qa.canvas import overlaps
from usd_shexp.qa.report_html import EXTRA_TITLE, ReportImage, heat_map_image, heat_ramp, ramp_legend, write_report
from usd_shexp.usd.validate.lights import SAME_LIGHTS, WithLights
from usd_shexp.usd.validate.report import ValidationReport

ALPHAS = (0.25, 1.0)
LIGHT = np.array([[0.0, 0.6, 0.8, 2.0, 1.8, 1.5, 4.0]])  # one 4-degree disc light toward the +z camera


def four_rows(resolution: int) -> preview.ProbeRender:
    """SHE, reference, split-sum + the disc light, split-sum: the rows the report draws for a probe with lights."""
    env = sky()
    views = preview.view_samples(resolution, "+z")
    chain = SplitSum.from_environment(env, face_size=8, samples=32)
    probe = make_probe(7)
    methods = {"she": probe, SAME_LIGHTS: WithLights(chain, LIGHT), "splitsum": chain}
    return preview.render_from_terms(probe, "/World/Probes/a_long_probe_name", methods, views,
                                     qa.reference_terms(env, views, ALPHAS), ALPHAS)


@pytest.mark.parametrize("resolution", [8, 16, 40])
def test_strip_and_heat_map_labels_never_overlap(resolution):
    """At 16 px the old layout ran the alpha headings together ("0.250.360.49...") and the figures into the
    row names; here every label and tile box is apart, at any tile size."""
    render = four_rows(resolution)
    assert render.methods == ["she", "reference", SAME_LIGHTS, "splitsum"]
    legend = preview.compose([render]).legend()
    assert_readable(legend)
    texts = [label["text"] for label in legend["labels"]]
    assert texts.count("0.25") == 1 and "split-sum + lights" in texts and "MSE SHE / split-sum + lights" in texts
    image, scales, boxes = heat_map_image(render)
    assert image.shape[0] > resolution * 6 and set(scales) == set(qa.MATERIALS)
    assert overlaps([b["box"] for b in boxes]) == []
    assert all(0 <= b["box"][0] < b["box"][2] <= image.shape[1] and b["box"][3] <= image.shape[0] for b in boxes)
    assert {f"white = {scales[m]:.3g}" for m in scales} <= {b["text"] for b in boxes}


def test_heat_map_legend_is_the_ramp_it_maps_through():
    """The legend bar's pixels are the ramp from 0 to 1 (the scale), the colours the tiles are mapped through."""
    image, _, boxes = heat_map_image(four_rows(8))
    x0, y0, x1, _ = next(b["box"] for b in boxes if b["text"] == "ramp")
    row = image[y0 + 2, x0:x1].astype(int)
    want = preview.quantize(heat_ramp(np.linspace(0.0, 1.0, x1 - x0))).astype(int)
    assert np.max(np.abs(row - want)) <= 1
    assert {"0", "0.5 x scale", "scale"} <= {b["text"] for b in boxes}
    page = ramp_legend({"dielectric": 0.0427, "gold": 0.821})
    assert "0.0427 (and above)" in page and "0.821 (and above)" in page and "linear-gradient" in page


def test_sample_preview_spheres_are_96_pixels_by_default():
    assert preview.view_samples().resolution == 96
    import argparse

    from usd_shexp.commands import preview as command

    parser = argparse.ArgumentParser()
    command.register(parser.add_subparsers())
    assert parser.parse_args(["preview", "s.usda", "-o", "x.png"]).resolution == 96


def test_report_shows_extra_images(tmp_path):
    """A section of pictures the caller gives (rendered frames, say): copied into the report, captions escaped."""
    frame = tmp_path / "frame cam.png"
    pixels = np.linspace(0, 255, 24 * 16 * 3).reshape(16, 24, 3).astype(np.uint8)
    assert oiio.ImageBuf(pixels).write(str(frame))
    report = ValidationReport(stage="s.usda").to_dict()
    index = write_report(report, [], tmp_path / "rep", extra=[ReportImage(str(frame), "camera <Main> & SHE")])
    page = index.read_text()
    assert f"<h2>{EXTRA_TITLE}</h2>" in page and html.escape("camera <Main> & SHE") in page
    (src,) = [s for s in page.split('src="')[1:]]
    copied = tmp_path / "rep" / src.split('"')[0]
    assert copied.parent.name == "extra" and copied.read_bytes() == frame.read_bytes()
    assert np.array_equal(read_png(copied), pixels)
    assert json.loads((tmp_path / "rep" / "report.json").read_text()) == report
    assert EXTRA_TITLE not in write_report(report, [], tmp_path / "plain").read_text()
    with pytest.raises(OSError, match="report image .*missing.png: cannot read it"):
        write_report(report, [], tmp_path / "bad", extra=[ReportImage(str(tmp_path / "missing.png"))])
