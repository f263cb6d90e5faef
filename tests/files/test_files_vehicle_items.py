"""Downloaded items -> QGC WPL 110 text -> the loaders' types (mavguide.files.vehicle_items): the writer
round-trips real Mission Planner rows, refuses what it cannot write with the item named, and any item
values (hypothesis) give a Mission / FenceSet or a clear MissionError, nothing else."""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mavguide.config import ConfigError  # noqa: E402
from mavguide.files.fence import FenceSet  # noqa: E402
from mavguide.files.geodesy import GeoPoint  # noqa: E402
from mavguide.files.mission import Mission, MissionError, parse_mission  # noqa: E402
from mavguide.files.vehicle_items import (  # noqa: E402
    LOCATION_COMMANDS,
    VehicleItem,
    VehicleMission,
    fence_from_vehicle,
    items_to_wpl,
    mission_from_vehicle,
    vehicle_label,
    with_home_item,
)

DATA = Path(__file__).parent / "data"
LABEL = vehicle_label("udpin:0.0.0.0:14550", 0)
ORIGIN = GeoPoint(-35.3632622, 149.1652376, 584.09)


def _rows(path: Path) -> list[list[float]]:
    """The numbers of each row, read here with a plain split (not the code under test)."""
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8-sig").splitlines()[1:]]
    return [[float(f) for f in ln.split()] for ln in lines if ln]


def _as_vehicle_sends(row: list[float], mission_type: int = 0) -> VehicleItem:
    """A row as ArduPilot sends it in MISSION_ITEM_INT (pymavlink's has_location decides the 1e7)."""
    seq, current, frame, command, p1, p2, p3, p4, x, y, z, auto = row
    loc = getattr(mavutil.mavlink.enums["MAV_CMD"].get(int(command)), "has_location", False)
    xi, yi = (round(x * 1e7), round(y * 1e7)) if loc else (int(x), int(y))
    return VehicleItem(int(seq), int(frame), int(command), int(current), int(auto), p1, p2, p3, p4, xi, yi, z,
                       mission_type)


def test_location_commands_are_pymavlinks_has_location() -> None:
    """Those of pymavlink's "all" dialect (mavutil.mavlink until a connection picks another), which
    holds ardupilotmega's (the service's dialect)."""
    from pymavlink.dialects.v20 import all as all_dialect
    from pymavlink.dialects.v20 import ardupilotmega

    def located(module: object) -> set[int]:
        enums = module.enums["MAV_CMD"]   # type: ignore[attr-defined]
        return {k for k, v in enums.items() if getattr(v, "has_location", False)}

    assert located(all_dialect) == LOCATION_COMMANDS
    assert located(ardupilotmega) <= LOCATION_COMMANDS


@pytest.mark.parametrize("name", ["ardupilot_autotest_DO_CHANGE_SPEED_mission.txt",
                                  "kuyash71_Lemniscate_mission.waypoints",
                                  "tj-uav_GroundStation_test.waypoints"])
def test_real_missions_round_trip_through_the_writer(name: str) -> None:
    rows = _rows(DATA / name)
    items = [_as_vehicle_sends(r) for r in rows]
    text = items_to_wpl(items, 0, LABEL)
    assert text == items_to_wpl(list(items), 0, LABEL)          # byte-stable
    assert text.startswith("QGC WPL 110\n") and text.endswith("\n") and "\r" not in text
    mission = mission_from_vehicle(items, LABEL)
    assert mission.path == LABEL and mission.home is not None
    got = [mission.home, *mission.items]
    assert len(got) == len(rows)
    for it, r in zip(got, rows, strict=True):
        assert [it.seq, it.current, it.frame, it.command, it.autocontinue] == [int(v) for v in
                                                                               (*r[:4], r[11])]
        # float32 on the wire: the shortest text of the float32 reads back as that float32
        for v, want in zip((it.param1, it.param2, it.param3, it.param4, it.z), (*r[4:8], r[10]), strict=True):
            assert v == pytest.approx(want, rel=1e-6, abs=1e-6)
        if it.command in LOCATION_COMMANDS:
            assert it.x == pytest.approx(r[8], abs=0.51e-7) and it.y == pytest.approx(r[9], abs=0.51e-7)
        else:   # ArduPilot sends x, y of other commands as integers: tj-uav's DO_SET_SERVO loses its lat/lon
            assert (it.x, it.y) == (int(r[8]), int(r[9]))


def test_lat_lon_are_written_exactly_from_the_integers() -> None:
    item = VehicleItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, -353632622, 1491652376, 584.09)
    row = "0\t1\t0\t16\t0\t0\t0\t0\t-35.3632622\t149.1652376\t584.09\t1"
    assert items_to_wpl([item], 0).splitlines()[1] == row
    neg = VehicleItem(0, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, -5, 7, 1.0)
    assert "\t-0.0000005\t0.0000007\t" in items_to_wpl([neg], 0)


def test_fence_items_become_the_rows_parse_fence_reads() -> None:
    rows = _rows(DATA / "nxxvaa_fence_test_mission.waypoints")[1:]     # ArduPilot sends no home row
    items = [_as_vehicle_sends([float(i), *r[1:]], 1) for i, r in enumerate(rows)]
    fence = fence_from_vehicle(items, vehicle_label("udpin:0.0.0.0:14550", 1), origin=ORIGIN)
    assert fence.inclusion_box_ned is not None and fence.obstacles == []
    assert any("declares 5" in w.message for w in fence.warnings)      # the real file's quirk, kept


@pytest.mark.parametrize(("change", "problem"), [
    ({"param4": math.nan}, "item 1 NAV_WAYPOINT (16): param4 is not finite (nan)"),
    ({"z": math.inf}, "item 1 NAV_WAYPOINT (16): z is not finite (inf)"),
    ({"param1": 2e9}, "item 1 NAV_WAYPOINT (16): param1 is out of range"),
    ({"x": 950_000_000}, "item 1 NAV_WAYPOINT (16): latitude 95.0000000 is outside [-90, 90] degrees"),
    ({"seq": 5}, "item 5 NAV_WAYPOINT (16): out of sequence (expected item 1)"),
    ({"frame": 300}, "frame must be a whole number from 0 to 255"),
    ({"mission_type": 1}, "mission_type 1, expected 0"),
])
def test_values_that_cannot_be_written_are_refused_naming_the_vehicle_and_item(
        change: dict[str, object], problem: str) -> None:
    good = [VehicleItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, -353632622, 1491652376, 584.0),
            VehicleItem(1, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, -353632000, 1491652000, 10.0)]
    bad = [good[0], replace(good[1], **change)]   # type: ignore[arg-type]
    with pytest.raises(MissionError) as e:
        mission_from_vehicle(bad, LABEL)
    assert str(e.value).startswith(f"{LABEL}:3: ") and problem in str(e.value)


def test_a_home_at_zero_zero_is_kept_with_a_warning() -> None:
    items = [VehicleItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0),
             VehicleItem(1, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, -353632000, 1491652000, 10.0)]
    mission = mission_from_vehicle(items, LABEL)
    assert mission.home is not None and "no home position" in mission.warnings[0].message


def test_the_digest_ignores_the_current_item_and_nothing_else() -> None:
    a = VehicleItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, -353632622, 1491652376, 584.0)
    b = VehicleItem(1, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, -353632000, 1491652000, 10.0)
    plan = VehicleMission((a, b))
    flown = VehicleMission((replace(a, current=0), replace(b, current=1)))
    assert plan != flown and plan.same_plan(flown) and plan.digest == flown.digest
    moved = VehicleMission((a, replace(b, z=10.5)))
    assert not plan.same_plan(moved)
    assert not plan.same_plan(VehicleMission((a, b), (replace(b, mission_type=1),)))
    assert VehicleMission((a, b)) == plan and hash(VehicleMission((a, b))) == hash(plan)


# -- fuzzing ------------------------------------------------------------------------------------------
_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                     st.floats(min_value=-1e10, max_value=1e10), st.integers(-2**33, 2**33),
                     st.sampled_from([0.0, -0.0, 1e9, -1e9, 1e-40]))
_small_ints = st.one_of(st.integers(0, 300), st.integers(-2, 70000))
_items = st.builds(
    VehicleItem, seq=st.integers(-1, 6),
    frame=st.one_of(st.sampled_from([0, 1, 2, 3, 5, 6, 10]), _small_ints),
    command=st.one_of(st.sampled_from([16, 22, 21, 178, 183, 5000, 5001, 5002, 5003, 5004, 5100]),
                      _small_ints),
    current=_small_ints, autocontinue=_small_ints, param1=_numbers, param2=_numbers, param3=_numbers,
    param4=_numbers, x=_numbers, y=_numbers, z=_numbers, mission_type=st.sampled_from([0, 0, 0, 1, 2]),
    xy=st.sampled_from(["int", "int", "float"]),
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_items, max_size=6), st.booleans())
def test_any_item_values_give_a_mission_or_a_clear_error(items: list[VehicleItem], fence: bool) -> None:
    label = vehicle_label("udpin:0.0.0.0:14550", 1 if fence else 0)
    try:
        if fence:
            result: Mission | FenceSet = fence_from_vehicle(items, label, origin=ORIGIN)
        else:
            result = mission_from_vehicle(items, label)
    except MissionError as e:
        assert str(e).startswith(label) and e.problems
        return
    except ConfigError as e:        # the loaders' base error: still a message naming the input
        assert str(e)
        return
    if isinstance(result, Mission):
        got = ([result.home] if result.home is not None else []) + list(result.items)
        assert len(got) == len(items)
        for it in got:
            values = (it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z)
            assert all(math.isfinite(v) and abs(v) <= 1e9 for v in values)
        again = parse_mission(items_to_wpl(items, 0, label), label)     # the same text, the same rows
        assert (again.home, again.items) == (result.home, result.items)
    else:
        assert isinstance(result, FenceSet)


def test_with_home_item_puts_the_home_in_front_of_a_px4_mission() -> None:
    """PX4's mission has no home item: the home becomes item 0 (frame 0, NAV_WAYPOINT, the integers of
    HOME_POSITION), the items move one seq up unchanged but for it, the fence stays; parse_mission reads
    item 0 as the home row."""
    wps = tuple(VehicleItem(i, 6, 16, int(i == 0), 1, 0.0, 0.0, 0.0, 0.0, lat, 1491652410, 1.0)
                for i, lat in enumerate((-353632519, -353631483, -353631483)))
    fence = (VehicleItem(0, 0, 5003, 0, 0, 30.0, 0.0, 0.0, 0.0, -353632610, 1491652300, 0.0, mission_type=1),)
    got = with_home_item(VehicleMission(wps, fence), (-35.363261, 149.16523, 584.09))
    assert got.items[0] == VehicleItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, -353632610, 1491652300, 584.09)
    assert got.items[1:] == tuple(replace(it, seq=it.seq + 1) for it in wps) and got.fence_items == fence
    m = mission_from_vehicle(got.items, LABEL)
    assert m.home is not None
    assert (m.home.x, m.home.y, m.home.z) == pytest.approx((-35.363261, 149.16523, 584.09))
    assert [it.x for it in m.items] == pytest.approx([-35.3632519, -35.3631483, -35.3631483], abs=1e-9)
