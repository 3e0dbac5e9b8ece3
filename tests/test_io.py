"""The run's outputs: state file round trips, VTU/PVD series, CSV step log (dem.io)."""

from __future__ import annotations

import csv
import dataclasses
import os
import xml.etree.ElementTree as ElementTree

import h5py
import meshio
import numpy as np
import pytest

from dem.bodies import Bodies, Material, MaterialTable, rot_dim
from dem.contacts import (
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    SPHERE_WALL,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
    CandidateTable,
)
from dem.errors import InputError
from dem.io import (
    DEFAULT_COLUMNS,
    StepLog,
    VtkSeriesWriter,
    read_extra,
    read_state,
    read_state_arrays,
    write_state,
)
from dem.io.state import FORMAT, SCHEMA, VERSION
from dem.obstacles import (
    DRIVE_FORCE,
    DRIVE_VELOCITY,
    PUNCH_BOX,
    PUNCH_CYLINDER,
    Punch,
    PunchDrive,
    box_walls,
)
from dem.scene import Scene

# --------------------------------------------------------------------------------------
# Scenes built by hand


def _materials(rng: np.random.Generator) -> MaterialTable:
    steel = Material("steel", 7800.0, 210e9, 0.3, 45.0, 460.0, 0.6)
    glass = Material("glass", 2500.0, 70e9, 0.22, 1.05, 840.0, 0.9)
    friction = rng.uniform(0.1, 0.5, (2, 2))
    restitution = rng.uniform(0.0, 0.3, (2, 2))
    return MaterialTable((steel, glass), friction + friction.T, restitution + restitution.T)


def _candidates(
    rng: np.random.Generator, dim: int, n_bodies: int, n_walls: int, count: int
) -> CandidateTable:
    """Random rows of every kind, with indices that point at real bodies and walls."""
    if count == 0:
        return CandidateTable(dim)
    kind = np.array([SPHERE_SPHERE, SPHERE_WALL, SPHERE_PUNCH] * count, dtype=np.int64)[:count]
    candidate = rng.integers(0, n_bodies - 1, count)
    antagonist = np.where(
        kind == SPHERE_SPHERE,
        rng.integers(candidate + 1, n_bodies),
        np.where(kind == SPHERE_WALL, rng.integers(0, n_walls, count), 0),
    )
    normal = rng.normal(size=(count, dim))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    status = np.array([STATUS_STICK, STATUS_SLIP, STATUS_NO_CONTACT] * count, dtype=np.int8)
    return CandidateTable(
        dim,
        kind=kind,
        candidate=candidate.astype(np.int64),
        antagonist=antagonist.astype(np.int64),
        gap=rng.normal(scale=1e-5, size=count),
        normal=normal,
        point=rng.uniform(0.0, 0.1, (count, dim)),
        impulse=rng.normal(scale=1e-4, size=(count, dim)),
        status=rng.permutation(status[:count]),
    )


def make_scene(dim: int, seed: int = 0, n: int = 9, n_candidates: int = 7, punch=True) -> Scene:
    """A small scene with every field set to non-default, seeded random values."""
    rng = np.random.default_rng(seed)
    materials = _materials(rng)
    box = np.array([0.12, 0.15]) if dim == 2 else np.array([0.1, 0.08, 0.15])
    bodies = Bodies.from_spheres(
        position=rng.uniform(0.01, 0.07, (n, dim)),
        radius=rng.uniform(1e-3, 2e-3, n),
        material=rng.integers(0, 2, n),
        materials=materials,
        temperature=293.15 + rng.uniform(0.0, 50.0, n),
    )
    bodies.velocity = rng.normal(size=(n, dim))
    bodies.spin = rng.normal(size=(n, rot_dim(dim)))
    bodies.fixed = rng.random(n) < 0.4
    walls = box_walls(box, material=0, temperature=293.15)
    walls.temperature = walls.temperature + rng.uniform(0.0, 10.0, walls.count)
    the_punch = None
    if punch:
        the_punch = Punch(
            shape=PUNCH_BOX if dim == 2 else PUNCH_CYLINDER,
            centre=np.append(box[:-1] / 2, 0.09),
            half=np.append(np.full(dim - 1, 0.015), 0.01),
            velocity=np.append(np.zeros(dim - 1), -0.01),
            material=1,
            temperature=1273.15,
            mass=0.37,
            drive=PunchDrive(mode=DRIVE_VELOCITY, speed=0.01, depth=0.002, force=12.5),
            surface_reference=0.075,
        )
    gravity = np.zeros(dim)
    gravity[-1] = -9.81
    return Scene(
        dim=dim,
        box=box,
        gravity=gravity,
        bodies=bodies,
        materials=materials,
        walls=walls,
        punch=the_punch,
        air_temperature=294.15,
        candidates=_candidates(rng, dim, n, walls.count, n_candidates),
        time=0.1 + 1e-17 * seed + 1.0 / 3.0,  # a time with a full mantissa
        step=433,
    )


def assert_bitwise_equal(expected: object, actual: object, where: str = "scene") -> None:
    """Every field of two (nested) dataclasses equal bitwise, with the same types/dtypes.

    Walks the dataclass fields themselves rather than the state layout, so a field added
    to Bodies, Punch, … and forgotten by the state file makes this fail.
    """
    if dataclasses.is_dataclass(expected):
        assert type(actual) is type(expected), where
        for f in dataclasses.fields(expected):
            assert_bitwise_equal(
                getattr(expected, f.name), getattr(actual, f.name), f"{where}.{f.name}"
            )
    elif isinstance(expected, np.ndarray):
        assert isinstance(actual, np.ndarray), where
        assert actual.dtype == expected.dtype, where
        assert actual.shape == expected.shape, where
        assert actual.tobytes() == expected.tobytes(), where  # bitwise, not just ==
    elif isinstance(expected, tuple | list):
        assert type(actual) is type(expected) and len(actual) == len(expected), where
        for k, (a, b) in enumerate(zip(expected, actual, strict=True)):
            assert_bitwise_equal(a, b, f"{where}[{k}]")
    else:
        assert type(actual) is type(expected), f"{where}: {type(actual)} vs {type(expected)}"
        assert actual == expected, where


# --------------------------------------------------------------------------------------
# State file


@pytest.mark.parametrize("dim", [2, 3])
def test_state_round_trip_is_bitwise(tmp_path, dim):
    scene = make_scene(dim, seed=dim)
    path = tmp_path / "state.h5"
    write_state(path, scene)
    assert_bitwise_equal(scene, read_state(path))


@pytest.mark.parametrize("dim", [2, 3])
def test_state_round_trip_without_punch_candidates_or_particles(tmp_path, dim):
    scene = make_scene(dim, n=0, n_candidates=0, punch=False)
    scene.bodies.fixed = np.zeros(0, dtype=bool)
    path = tmp_path / "empty.h5"
    write_state(path, scene)
    back = read_state(path)
    assert back.punch is None
    assert back.candidates.normal.shape == (0, dim)  # empty but correctly shaped
    assert_bitwise_equal(scene, back)


def test_state_round_trip_force_drive_and_box_punch_in_3d(tmp_path):
    scene = make_scene(3)
    scene.punch.shape = PUNCH_BOX
    scene.punch.drive = PunchDrive(mode=DRIVE_FORCE, speed=0.0, depth=0.0, force=-3.5)
    write_state(tmp_path / "s.h5", scene)
    assert_bitwise_equal(scene, read_state(tmp_path / "s.h5"))


def test_state_file_declares_format_version_and_units(tmp_path):
    path = tmp_path / "state.h5"
    write_state(path, make_scene(2))
    with h5py.File(path, "r") as file:
        assert file.attrs["format"] == FORMAT == "demfem-state"
        assert file.attrs["version"] == VERSION == 1
        assert file.attrs["dim"] == 2
        assert file["bodies/temperature"].attrs["units"] == "K"
        assert file["bodies/position"].attrs["units"] == "m"
        assert file["candidates/impulse"].attrs["units"] == "N*s"
        for group, schema in SCHEMA.items():
            for name, *_ in schema:
                assert "units" in file[f"{group}/{name}"].attrs, f"{group}/{name}"


def test_state_arrays_and_extra(tmp_path):
    scene = make_scene(3)
    reference = np.random.default_rng(1).normal(size=(scene.bodies.count, 3))
    extra = {
        "verlet_reference": reference,
        "frozen": True,
        "note": "packed",
        "solver": {"sweeps": 17},
    }
    path = tmp_path / "state.h5"
    write_state(path, scene, extra=extra)

    back = read_extra(path)
    assert back["verlet_reference"].tobytes() == reference.tobytes()
    assert back["frozen"] is True and back["note"] == "packed" and back["solver"] == {"sweeps": 17}

    arrays = read_state_arrays(path)
    assert arrays["bodies/temperature"].tobytes() == scene.bodies.temperature.tobytes()
    assert arrays["walls/names"].tolist() == list(scene.walls.names)
    assert arrays["scene/step"] == 433
    assert arrays["extra/verlet_reference"].shape == (scene.bodies.count, 3)
    write_state(tmp_path / "plain.h5", scene)
    assert read_extra(tmp_path / "plain.h5") == {}


def test_bad_extra_rejected_and_file_left_intact(tmp_path):
    """A write that fails half way (here on an unstorable extra) leaves the old file."""
    path = tmp_path / "state.h5"
    first = make_scene(2, seed=1)
    write_state(path, first)
    before = path.read_bytes()
    with pytest.raises(ValueError, match="cannot store"):
        write_state(path, make_scene(2, seed=2), extra={"bad": {"x": object()}})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["state.h5"]  # no temporary file left behind


def test_inconsistent_scene_is_rejected_before_writing(tmp_path):
    scene = make_scene(2)
    scene.bodies.temperature = scene.bodies.temperature[:-1]
    with pytest.raises(ValueError, match="bodies/temperature"):
        write_state(tmp_path / "state.h5", scene)
    assert os.listdir(tmp_path) == []


def test_missing_or_unwritable_path_gives_input_error(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_state(tmp_path / "absent.h5")
    with pytest.raises(InputError, match="cannot be written"):
        write_state(tmp_path / "no" / "dir" / "state.h5", make_scene(2))


def test_not_hdf5_gives_input_error(tmp_path):
    path = tmp_path / "junk.h5"
    path.write_bytes(b"this is not an HDF5 file\n" * 50)
    with pytest.raises(InputError, match="not a readable HDF5 file"):
        read_state(path)


def test_truncated_file_gives_input_error(tmp_path):
    path = tmp_path / "state.h5"
    write_state(path, make_scene(3))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError):
        read_state(path)


def test_corrupted_data_gives_input_error(tmp_path):
    """A flipped bit inside an array is caught by the per-dataset checksum."""
    path = tmp_path / "state.h5"
    write_state(path, make_scene(3, n=40))
    with h5py.File(path, "r") as file:
        chunk = file["bodies/temperature"].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    data[chunk.byte_offset + 17] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="/bodies/temperature"):
        read_state(path)


def _edit(path, action):
    with h5py.File(path, "r+") as file:
        action(file)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (lambda f: f.attrs.__setitem__("format", "something-else"), "format"),
        (lambda f: f.attrs.__delitem__("format"), "format"),
        (lambda f: f.attrs.__setitem__("version", VERSION + 1), "version"),
        (lambda f: f.attrs.__setitem__("dim", 4), "dim"),
        (lambda f: f.__delitem__("bodies/mass"), "/bodies/mass"),
        (lambda f: f.__delitem__("candidates"), "/candidates/kind"),
        (lambda f: f.__delitem__("punch/drive_force"), "/punch/drive_force"),
        (
            lambda f: (
                f.__delitem__("bodies/spin"),
                f.create_dataset("bodies/spin", data=np.zeros((9, 3))),
            ),
            "/bodies/spin",
        ),
        (
            lambda f: (
                f.__delitem__("bodies/material"),
                f.create_dataset("bodies/material", data=np.zeros(9)),
            ),
            "dtype",
        ),
    ],
)
def test_invalid_state_file_gives_input_error(tmp_path, action, message):
    path = tmp_path / "state.h5"
    write_state(path, make_scene(2, n=9))
    _edit(path, action)
    with pytest.raises(InputError, match=message) as info:
        read_state(path)
    assert info.value.field == str(path)


# --------------------------------------------------------------------------------------
# VTU / PVD


def _read_pvd(path) -> list[tuple[float, str]]:
    root = ElementTree.parse(path).getroot()
    assert root.tag == "VTKFile" and root.attrib["type"] == "Collection"
    return [(float(d.attrib["timestep"]), d.attrib["file"]) for d in root.iter("DataSet")]


@pytest.mark.parametrize("dim", [2, 3])
def test_particles_vtu_holds_the_particle_arrays(tmp_path, dim):
    scene = make_scene(dim, seed=5)
    n = scene.bodies.count
    heat = np.linspace(0.0, 1.0, n)
    writer = VtkSeriesWriter(tmp_path, prefix="run_")
    assert writer.write(scene, dt=1e-3, point_data={"heat_flow": heat}) == 0

    mesh = meshio.read(tmp_path / "run_particles_000000.vtu")
    assert mesh.points.shape == (n, 3)
    np.testing.assert_array_equal(mesh.points[:, :dim], scene.bodies.position)
    if dim == 2:
        np.testing.assert_array_equal(mesh.points[:, 2], 0.0)
    np.testing.assert_array_equal(mesh.cells_dict["vertex"].ravel(), np.arange(n))
    data = mesh.point_data
    np.testing.assert_array_equal(data["radius"], scene.bodies.radius)
    np.testing.assert_array_equal(data["temperature"], scene.bodies.temperature)
    np.testing.assert_array_equal(data["material"], scene.bodies.material)
    np.testing.assert_array_equal(data["fixed"], scene.bodies.fixed)
    np.testing.assert_array_equal(data["heat_flow"], heat)
    assert data["velocity"].shape == data["spin"].shape == (n, 3)
    np.testing.assert_array_equal(data["velocity"][:, :dim], scene.bodies.velocity)
    if dim == 2:
        np.testing.assert_array_equal(data["velocity"][:, 2], 0.0)
        np.testing.assert_array_equal(data["spin"][:, :2], 0.0)
        np.testing.assert_array_equal(data["spin"][:, 2], scene.bodies.spin[:, 0])
    else:
        np.testing.assert_array_equal(data["spin"], scene.bodies.spin)


@pytest.mark.parametrize("dim", [2, 3])
def test_contacts_vtu_has_one_line_per_active_candidate(tmp_path, dim):
    scene = make_scene(dim, seed=7, n_candidates=12)
    dt = 2.5e-3
    VtkSeriesWriter(tmp_path).write(scene, dt)
    mesh = meshio.read(tmp_path / "contacts_000000.vtu")

    table = scene.candidates
    rows = np.flatnonzero(table.status != STATUS_NO_CONTACT)
    assert 0 < rows.size < table.count  # the data exercises the selection
    lines = mesh.cells_dict["line"]
    assert lines.shape == (rows.size, 2)
    cell = {name: values[0] for name, values in mesh.cell_data.items()}
    np.testing.assert_array_equal(cell["normal_force"], table.impulse[rows, 0] / dt)
    np.testing.assert_allclose(
        cell["tangential_force"], np.linalg.norm(table.impulse[rows, 1:], axis=1) / dt, rtol=1e-15
    )
    assert cell["normal"].shape == (rows.size, 3)
    np.testing.assert_array_equal(cell["normal"][:, :dim], table.normal[rows])
    np.testing.assert_array_equal(cell["status"], table.status[rows])
    np.testing.assert_array_equal(cell["kind"], table.kind[rows])
    np.testing.assert_array_equal(cell["candidate"], table.candidate[rows])

    position = scene.bodies.position
    for line, row in zip(lines, rows, strict=True):
        start, end = mesh.points[line, :dim]
        np.testing.assert_array_equal(start, position[table.candidate[row]])
        if table.kind[row] == SPHERE_SPHERE:
            np.testing.assert_array_equal(end, position[table.antagonist[row]])
        else:  # wall or punch: to the contact point
            np.testing.assert_array_equal(end, table.point[row])


def test_contact_mask_selects_candidates(tmp_path):
    scene = make_scene(3, n_candidates=6)
    mask = np.zeros(6, dtype=bool)
    mask[[1, 4]] = True
    VtkSeriesWriter(tmp_path).write(scene, 1e-3, contact_mask=mask)
    mesh = meshio.read(tmp_path / "contacts_000000.vtu")
    np.testing.assert_array_equal(mesh.cell_data["candidate"][0], scene.candidates.candidate[mask])
    with pytest.raises(ValueError, match="dt"):
        VtkSeriesWriter(tmp_path / "b").write(scene, 0.0)


def test_empty_contact_set_gives_a_valid_file(tmp_path):
    scene = make_scene(2, n_candidates=0)
    VtkSeriesWriter(tmp_path).write(scene, 1e-3)
    path = tmp_path / "contacts_000000.vtu"
    piece = ElementTree.parse(path).getroot().find("UnstructuredGrid/Piece")
    assert piece.attrib == {"NumberOfPoints": "0", "NumberOfCells": "0"}
    names = {a.attrib["Name"] for a in piece.find("CellData")}
    assert {"normal_force", "tangential_force", "normal", "status", "kind"} <= names
    # meshio 5.3.5 cannot read a zero-cell VTU back; VTK (what ParaView uses) must.
    vtk = pytest.importorskip("vtk")
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    assert reader.GetErrorCode() == 0
    grid = reader.GetOutput()
    assert grid.GetNumberOfCells() == 0
    assert grid.GetCellData().HasArray("normal_force")


def test_pvd_lists_every_frame_with_its_time_after_each_write(tmp_path):
    scene = make_scene(2)
    writer = VtkSeriesWriter(tmp_path / "out")
    times = [0.0, 1e-3, 2.0e-3 + 1e-19, 1.0 / 3.0]
    for k, time in enumerate(times):
        scene.time = time
        writer.write(scene, 1e-3)
        # Valid after every write: a run that dies now still leaves a readable series.
        for series in ("particles", "contacts"):
            entries = _read_pvd(tmp_path / "out" / f"{series}.pvd")
            assert entries == [(t, f"{series}_{j:06d}.vtu") for j, t in enumerate(times[: k + 1])]
            assert all((tmp_path / "out" / name).is_file() for _, name in entries)
    assert writer.frames == times
    assert sorted(os.listdir(tmp_path / "out")) == sorted(
        [f"{s}_{k:06d}.vtu" for s in ("particles", "contacts") for k in range(4)]
        + ["particles.pvd", "contacts.pvd"]
    )  # no temporary files left


def test_bad_point_data_is_rejected(tmp_path):
    scene = make_scene(2)
    writer = VtkSeriesWriter(tmp_path)
    with pytest.raises(ValueError, match="expected shape"):
        writer.write(scene, 1e-3, point_data={"x": np.zeros(scene.bodies.count + 1)})
    with pytest.raises(ValueError, match="built-in"):
        writer.write(scene, 1e-3, point_data={"radius": np.zeros(scene.bodies.count)})
    with pytest.raises(InputError):
        VtkSeriesWriter(tmp_path, prefix="a/b")


# --------------------------------------------------------------------------------------
# CSV step log


def _read_csv(path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as file:
        return list(csv.reader(file))


def test_step_log_header_and_values(tmp_path):
    path = tmp_path / "logs" / "steps.csv"
    time = 1.0 / 3.0  # needs all 17 digits to read back
    with StepLog(path) as log:
        log.write(
            {"step": 1, "time": time, "kinetic_energy": np.float64(2.5e-7), "converged": True}
        )
        log.write({"step": np.int64(2), "residual": float("nan"), "converged": np.bool_(False)})
        log.write({"punch_force": None, "rebuilds": 3})
    assert log.closed
    rows = _read_csv(path)
    assert rows[0] == list(DEFAULT_COLUMNS)
    assert len(rows) == 4 and all(len(row) == len(DEFAULT_COLUMNS) for row in rows)
    first = dict(zip(rows[0], rows[1], strict=True))
    assert first["step"] == "1" and float(first["time"]) == time
    assert float(first["kinetic_energy"]) == 2.5e-7 and first["converged"] == "1"
    assert first["loaded_contacts"] == "" and first["punch_position"] == ""
    # The contact counts are named for what they hold (issue 16), widest first.
    assert rows[0][3:6] == ["candidates", "solved_candidates", "loaded_contacts"]
    second = dict(zip(rows[0], rows[2], strict=True))
    assert second["step"] == "2" and np.isnan(float(second["residual"]))
    assert second["converged"] == "0"
    third = dict(zip(rows[0], rows[3], strict=True))
    assert third["punch_force"] == "" and third["rebuilds"] == "3"


def test_step_log_rejects_unknown_and_invalid_columns(tmp_path):
    with StepLog(tmp_path / "a.csv") as log:
        with pytest.raises(InputError, match="kinetic_enrgy"):
            log.write({"kinetic_enrgy": 1.0})
        with pytest.raises(ValueError, match="not a scalar"):
            log.write({"time": [1.0, 2.0]})
    with pytest.raises(ValueError, match="closed"):
        log.write({"step": 1})
    with pytest.raises(InputError, match="unique"):
        StepLog(tmp_path / "b.csv", columns=("step", "time", "step"))
    with pytest.raises(InputError):
        StepLog(tmp_path / "c.csv", columns=("step", ""))


def test_step_log_is_flushed_while_running(tmp_path):
    path = tmp_path / "steps.csv"
    log = StepLog(path, columns=("step", "time"), flush_every=3)
    assert _read_csv(path) == [["step", "time"]]  # the header is on disk at once
    log.write({"step": 1})
    log.write({"step": 2})
    assert len(_read_csv(path)) == 1  # buffered
    log.write({"step": 3})
    assert [row[0] for row in _read_csv(path)] == ["step", "1", "2", "3"]
    log.write({"step": 4})
    log.close()
    assert [row[0] for row in _read_csv(path)] == ["step", "1", "2", "3", "4"]


def test_step_log_append_checks_the_header(tmp_path):
    path = tmp_path / "steps.csv"
    with StepLog(path, columns=("step", "time")) as log:
        log.write({"step": 1, "time": 0.5})
    with StepLog(path, columns=("step", "time"), append=True) as log:
        log.write({"step": 2, "time": 1.0})
    assert _read_csv(path) == [["step", "time"], ["1", "0.5"], ["2", "1.0"]]
    with pytest.raises(InputError, match="header"):
        StepLog(path, columns=("step", "kinetic_energy"), append=True)


def test_the_state_modules_split_keeps_the_old_import_paths():
    # Issue 13: dem/io/state.py (707 lines) split: the layout and the value checks moved
    # to dem.io.state_layout; what others import from dem.io.state is the same object.
    import importlib
    import inspect

    import dem.io.state as state
    import dem.io.state_layout as layout

    for name in ("FORMAT", "SCHEMA", "VERSION", "VALUE_CHECKS", "check_values"):
        assert getattr(state, name) is getattr(layout, name), name
    for module in (state, layout):
        assert module.__doc__ and all(hasattr(module, name) for name in module.__all__)
        assert len(inspect.getsource(module).splitlines()) < 600, module.__name__
    assert importlib.import_module("dem.io").read_state is state.read_state
    # The datasets without a value check: a
    # bool flag, two lists of names and the antagonist (checked against its kind in
    # check_values).
    keys = {f"{group}/{name}" for group, rows in SCHEMA.items() for name, *_ in rows}
    unchecked = {"bodies/fixed", "materials/name", "walls/names", "candidates/antagonist"}
    assert keys - set(state.VALUE_CHECKS) == unchecked


def test_a_nan_surface_reference_is_refused_naming_the_dataset(tmp_path):
    # The punch's drive depth is measured from it: a NaN there would set a NaN target.
    path = tmp_path / "state.h5"
    write_state(path, make_scene(2, n=9))
    _edit(path, lambda f: f["punch/surface_reference"].__setitem__((), np.nan))
    with pytest.raises(InputError, match="punch/surface_reference") as info:
        read_state(path)
    assert str(path) in info.value.field
