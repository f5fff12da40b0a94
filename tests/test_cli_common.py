"""The CLI's readable summary table (stderr): nested figures as dotted rows, never truncated JSON."""

from inspect_cli.cli._common import summary_rows


def test_summary_rows_flatten_and_format():
    rows = dict(
        summary_rows(
            {
                "rms_px": 0.123456,
                "steps": {"c2c": {"rms_px": 0.2, "ok": True}},
                "transforms": [{"name": "T_boom_left", "rotation_deg": 1.0}],
                "roi": [3.5, 9.5, -6.5, 6.5],
                "frames": list(range(140)),
                "empty": [],
            }
        )
    )
    assert rows["rms_px"] == "0.1235"
    assert rows["steps.c2c.rms_px"] == "0.2" and rows["steps.c2c.ok"] == "True"
    assert rows["transforms.T_boom_left.rotation_deg"] == "1"
    assert rows["roi"] == "3.5, 9.5, -6.5, 6.5"
    assert rows["frames"] == "140 items (--json for all)"
    assert rows["empty"] == "-"
