"""Small pieces of the report, without building one: stage records, section titles, notes."""

from __future__ import annotations

import math
from pathlib import Path

from reports.provenance import recorded_inputs
from reports.sections.coverage import band_note, rig_band
from reports.sections.maps import REFERENCE_KINDS, title_for


def test_recorded_inputs_reads_the_stage_record_format():
    # toolkit.stages._runner writes {label: {"path", "sha256", "bytes"}}
    rec = {"inputs": {"compared": {"path": "/r/map.ply", "sha256": "ab", "bytes": 3},
                      "reference": {"path": "/d/gt.pcd", "sha256": None}}}
    assert recorded_inputs(rec) == {"compared": Path("/r/map.ply"), "reference": Path("/d/gt.pcd")}
    assert recorded_inputs({"inputs": {"x": {"sha256": "ab"}, "y": 3}}) == {}
    for bad in (None, [], {"inputs": ["a"]}, {"config": {}}):
        assert recorded_inputs(bad) == {}


def test_section_title_names_each_reference_as_its_heading_does():
    assert title_for([], False) == "Maps (Figs. 9-17)"
    t = title_for(["VLP-16 map", "TLS", "VLP-16 map"], True)
    assert t == "Maps and cloud-to-cloud distances to the VLP-16 map and the TLS reference cloud (Figs. 9-18)"
    assert title_for(["map", "unknown"], False) == ("Cloud-to-cloud distances to another map and a reference of "
                                                    "unrecorded kind (Figs. 11, 12, 16)")
    assert all(REFERENCE_KINDS[k][0] in title_for([k], False) for k in REFERENCE_KINDS)


def test_band_note_numbers_come_from_the_field_of_view():
    from toolkit.evaluation.coverage import MIRROR_RIG

    lo, hi = math.degrees(MIRROR_RIG.el_min), math.degrees(MIRROR_RIG.el_max)
    assert rig_band().startswith(f"{hi - lo:.1f}° band from {lo:+.1f}° to {hi:+.1f}°")
    assert f"{abs(lo):.1f}° on one side, {abs(hi):.1f}° on the other" in band_note()
