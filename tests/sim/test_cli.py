from pathlib import Path

from mammoth.sim.cli import main


def test_cli_record_and_render(tmp_path, capsys):
    rc = main(["record", "--minutes", str(2.0 / 60), "--worlds", "2", "--out", str(tmp_path / "bags"), "--format",
               "mcap", "--seed", "1", "--set", "sensors.lidar.points_per_scan=1000", "--set", "sensors.rgb.width=64",
               "--set", "sensors.rgb.height=48", "--set", "sensors.thermal.width=64",
               "--set", "sensors.thermal.height=48", "--set", "world.half_extent=10.0"])
    assert rc == 0
    bags = sorted(Path(tmp_path / "bags").glob("*.mcap"))
    assert len(bags) == 2 and "recorded" in capsys.readouterr().out
    rc = main(["render", "--seed", "2", "--biome", "clear_trail", "--out", str(tmp_path / "prev"), "--seconds", "4",
               "--frames", "2", "--set", "world.half_extent=10.0"])
    assert rc == 0
    assert (tmp_path / "prev" / "map.png").stat().st_size > 10_000
    assert (tmp_path / "prev" / "strip.png").stat().st_size > 10_000
