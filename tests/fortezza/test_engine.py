"""fortezza.engine on a real Dask engine: the markers step on worker processes writes
the same JSON as a local run; bad clusters are refused before any work starts; a
killed worker costs only its tasks.

The site: a copy of the processed quick site whose later epochs keep only their
d3m photos (6 each), so that the markers step has little to do; the reference epoch
stays unchanged (cached) and the later epochs are the tasks.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from bench.distributed import without_timings  # noqa: E402
from fortezza.engine import check_workers, connect, map_tasks  # noqa: E402
from fortezza.errors import UserError  # noqa: E402
from fortezza.io import read_json  # noqa: E402
from fortezza.site import SiteFolder  # noqa: E402
from overlays.cracks.pipeline import run as cracks  # noqa: E402
from overlays.markers.pipeline import run as markers  # noqa: E402

"""The only keys allowed to differ between runs: wall-clock timings and when/where."""


def _small_site(processed: SiteFolder, dst: Path, epochs: list[str]) -> SiteFolder:
    """Copy of `processed` keeping the reference epoch and `epochs` (their d3m photos)."""
    shutil.copytree(processed.root, dst, symlinks=True)
    site = SiteFolder(dst)
    ref = site.epochs()[0]
    for e in site.epochs():
        if e == ref:
            continue
        if e not in epochs:
            shutil.rmtree(dst / "photos" / e)
            (dst / "markers" / f"{e}.json").unlink(missing_ok=True)
            continue
        for d in (dst / "photos" / e).iterdir():
            if d.name != "d3m":
                shutil.rmtree(d)
    return site


def _same(a: Any, b: Any, *, rel: float = 1e-5, abs_: float = 1e-9) -> bool:
    """Equal, numbers within `rel` (relative) or `abs_` (absolute, near zero).

    Not bit-identical, and why: Dask worker processes run NumPy's BLAS and OpenCV on
    one thread (Dask sets OMP_NUM_THREADS=1 for them), the local process on every
    core; the different summation order is rounding (1e-16), which the iterative
    bundle adjustment carries to ~2e-10 m in the marker frames and ~6e-7 relative in
    the smallest off-diagonal covariance terms (measured on the quick site). Anything
    beyond rounding (a missing key, another status, a marker dropped, a micrometre
    off) still fails.
    """
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k], rel=rel, abs_=abs_) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(
            _same(x, y, rel=rel, abs_=abs_) for x, y in zip(a, b, strict=True)
        )
    if isinstance(a, bool) or isinstance(b, bool):
        return a == b
    if isinstance(a, int | float) and isinstance(b, int | float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return abs(a - b) <= max(rel * max(abs(a), abs(b)), abs_)
    return a == b


def _outputs(site: SiteFolder) -> dict[str, Any]:
    files = sorted((site.root / "markers").glob("*.json")) + [site.reports_dir / "markers.json"]
    return {f.name: without_timings(read_json(f)) for f in files}


def _measured_here(processed: SiteFolder, dst: Path, epochs: list[str]) -> tuple[SiteFolder, Any]:
    """(the small site after a local markers run, its outputs).

    A copy keeps its fingerprints (site-relative paths): the local run finds the
    reference epoch unchanged and measures the later epochs, whose photos were thinned;
    `_forget_later` then makes those the only work left, for the engine under test.
    """
    site = _small_site(processed, dst, epochs)
    result = markers(site, show_progress=False)
    assert all(result.epochs[e] == "ok" for e in epochs), result.epochs
    return site, _outputs(site)


def _forget_later(site: SiteFolder) -> list[str]:
    ref, *later = site.epochs()
    for e in later:
        (site.root / "markers" / f"{e}.json").unlink()
    return later


@pytest.fixture(scope="module")
def one_epoch(processed_site: SiteFolder, tmp_path_factory: pytest.TempPathFactory):
    later = processed_site.epochs()[-1]
    return _measured_here(processed_site, tmp_path_factory.mktemp("engine") / "site", [later])


@pytest.fixture(scope="module")
def two_epochs(processed_site: SiteFolder, tmp_path_factory: pytest.TempPathFactory):
    later = processed_site.epochs()[1:]
    return _measured_here(processed_site, tmp_path_factory.mktemp("engine2") / "site", later)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


def _square(x: int) -> int:
    return x * x


def test_map_tasks_in_process_keeps_the_order() -> None:
    assert list(map_tasks(_square, [3, 1, 2])) == [(3, 9), (1, 1), (2, 4)]


def test_markers_on_worker_processes_match_the_local_run(one_epoch, cluster) -> None:
    site, local = one_epoch
    later = _forget_later(site)
    with connect(cluster.scheduler_address, [site.root]) as client:
        assert client is not None
        result = markers(site, show_progress=False)
    assert [result.epochs[e] for e in later] == ["ok"]  # measured on a worker
    assert _same(_outputs(site), local)


def _crack_outputs(site: SiteFolder) -> dict[str, Any]:
    """The crack step's records, overlay pictures and report, timings left out."""
    out: dict[str, Any] = {"report": without_timings(read_json(site.reports_dir / "cracks.json"))}
    for f in sorted((site.root / "cracks").rglob("*")):
        if f.suffix == ".json":
            out[f.relative_to(site.root).as_posix()] = without_timings(read_json(f))
        elif f.suffix == ".png":
            out[f.relative_to(site.root).as_posix()] = f.read_bytes()
    return out


def test_closeups_on_worker_processes_match_the_local_run(one_epoch, cluster) -> None:
    """The crack step: every close-up a task; records and pictures as a local run's."""
    site, _ = one_epoch
    here = cracks(site, force=True, show_progress=False)
    assert here.n_ok >= 3, "the quick site's close-ups are measurable"
    local = _crack_outputs(site)
    with connect(cluster.scheduler_address, [site.root]):
        there = cracks(site, force=True, show_progress=False)
    assert (there.n_ok, there.n_failed) == (here.n_ok, here.n_failed)
    assert _same(_crack_outputs(site), local)


def _ran(stream: Any, fn: str) -> int:
    """How many tasks of function `fn` the workers ran (a `get_task_stream` record)."""
    return sum(str(t["key"]).startswith(f"{fn}-") for t in stream.data)


def _few_photos_of_the_crack(processed: SiteFolder, dst: Path, n: int) -> SiteFolder:
    """Copy of `processed` (model, no dense/texture files) whose reference epoch keeps
    `n` of its photos from 3 m, every other one (posed in model/sparse, they see the
    crack from far enough apart for the map's vote)."""
    skip = shutil.ignore_patterns("dense", "mesh_full.ply", "mesh.obj", "texture.png",
                                  "closeups", "cracks", "missions", "lod")  # fmt: skip
    site = SiteFolder(shutil.copytree(processed.root, dst, symlinks=True, ignore=skip))
    ref = site.photos_dir / site.epochs()[0]
    keep = set(sorted((ref / "d3m").iterdir())[::2][:n])
    for p in ref.rglob("*"):
        if p.is_file() and p not in keep:
            p.unlink()
    return site


def _map_outputs(site: SiteFolder) -> dict[str, Any]:
    """The crack map, its report and every photo's segmentation (read back), timings
    left out."""
    from overlays.cracks.crackmap import read_view

    out: dict[str, Any] = {
        "map": without_timings(read_json(site.cracks_dir / "map.json")),
        "report": without_timings(read_json(site.reports_dir / "crackmap.json")),
    }
    for f in sorted((site.cracks_dir / "map").rglob("*.npz")):
        v = read_view(f)
        assert v is not None
        out[f.name] = (
            v.name,
            v.mask.tobytes(),
            v.scale,
            v.centre_px.tobytes(),
            v.width_px.tobytes(),
        )
    return out


def test_crack_map_photos_on_worker_processes_match_the_local_run(
    processed_site, cluster, tmp_path
) -> None:
    """The façade crack map: every photo's segmentation a task (with
    --ship-inputs too: the task carries its photo); the map, merged on the driver, and
    the photos' segmentations as a local run's. Three photos, the classical
    segmentation at 800 px keep it short (18 CPU-s; the CNN's default costs ~160)."""
    from overlays.cracks.crackmap import run as crackmap
    from overlays.cracks.mapping import CrackMapConfig

    cfg = CrackMapConfig(method="classical", max_side_px=800)
    site = _few_photos_of_the_crack(processed_site, tmp_path / "site", 3)
    here = crackmap(site, config=cfg, show_progress=False)
    assert (here.n_photos, here.n_skipped) == (3, 0) and here.n_cracks > 0
    local = _map_outputs(site)
    assert len(local) == 2 + 3
    for ship in (False, True):
        with (
            connect(cluster.scheduler_address, [site.root], ship_inputs=ship) as client,
            distributed.get_task_stream(client) as tasks,
        ):
            there = crackmap(site, config=cfg, force=True, show_progress=False)
        assert _ran(tasks, "_segment_job") == 3  # on the workers
        assert (there.n_cracks, there.n_photos) == (here.n_cracks, here.n_photos)
        assert _same(_map_outputs(site), local), f"ship_inputs={ship}"
    assert not list(site.root.rglob(".*.tmp-*")), "half-written files left"


def test_dense_pairs_on_worker_processes_match_the_local_run(processed_site, cluster) -> None:
    """Dense stereo (SGBM): every pair's depth map a task, the fusion here; the mesh
    as a local run's. Six survey photos at 480 px keep it short."""
    import pycolmap

    from reconstruct.dense import DenseConfig, run_dense

    rec = pycolmap.Reconstruction(processed_site.model_dir / "sparse")
    frames = sorted(rec.reg_frame_ids())
    for f in frames[:20] + frames[26:]:
        rec.deregister_frame(f)
    assert rec.num_reg_images() == 6
    images = processed_site.model_dir / "work" / "images"
    cfg = DenseConfig(max_size_px=480, use_cuda="never")
    here = run_dense(rec, images, cfg, show_progress=False)
    assert here.n_pairs >= 6 and len(here.faces) > 1000
    with (
        connect(cluster.scheduler_address, [processed_site.root]) as client,
        distributed.get_task_stream(client) as tasks,
    ):
        there = run_dense(rec, images, cfg, show_progress=False)
    assert _ran(tasks, "_pair_job") == here.n_pairs  # on the workers
    assert (there.n_pairs, there.n_depth_px, there.voxel_m) == (
        here.n_pairs,
        here.n_depth_px,
        here.voxel_m,
    )
    # the same surface; the TSDF mesh's vertex and face order differs from run to run
    # (open3d's parallel hash map), between two local runs too: compared as sets
    assert np.array_equal(_rows(there.vertices[there.faces]), _rows(here.vertices[here.faces]))
    colored = [np.hstack([r.vertices, r.colors]) for r in (here, there)]
    assert np.array_equal(_rows(colored[0]), _rows(colored[1]))


def _rows(a: np.ndarray) -> np.ndarray:
    """The rows of `a` (flattened after the first axis), sorted: an order-free view."""
    flat = a.reshape(len(a), -1)
    return flat[np.lexsort(flat.T[::-1])]


def test_sample_site_photos_rendered_on_worker_processes_match_the_local_run(
    quick_site, cluster
) -> None:
    """The sample-site renderer: every photo a task, each worker building the scene
    once; the photos' bytes are those the local run wrote (the quick site)."""
    import dataclasses

    from sample_site.generate import _render_all, build_scene
    from sample_site.photo import photo_path

    model = build_scene("quick", 0)
    few = dataclasses.replace(model, shots=model.shots[:2])
    with connect(cluster.scheduler_address) as client, distributed.get_task_stream(client) as ts:
        out = list(_render_all(few, ideal=False, workers=1, sheet_names={few.shots[1].name}))
    assert _ran(ts, "_render_task") == 2  # on the workers
    assert [shot for shot, *_ in out] == few.shots  # in the shots' order
    for shot, data, info, small in out:
        date = model.layout.epochs[shot.epoch].date
        assert data == photo_path(quick_site.photos_dir / date, shot, ideal=False).read_bytes()
        assert info["rays"] > 0
        assert (small is not None) == (shot is few.shots[1])


def test_unreachable_scheduler_is_one_clear_message(tmp_path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed once the block ends: nobody listens
    with (
        pytest.raises(UserError, match="cannot reach the Dask scheduler"),
        connect(f"tcp://127.0.0.1:{port}"),
    ):
        pytest.fail("connected to nothing")


def test_workers_that_cannot_see_the_site_are_refused(cluster, tmp_path) -> None:
    (tmp_path / "site.toml").write_text('name = "x"\n')
    (tmp_path / "empty").mkdir()
    with distributed.Client(cluster.scheduler_address) as client:
        assert check_workers(client, [tmp_path]) == 2
        with pytest.raises(UserError, match="does not see"):
            check_workers(client, [tmp_path / "nowhere"])
        with pytest.raises(UserError, match="does not see"):
            check_workers(client, [tmp_path / "empty"])  # a folder, but not the site


def test_workers_with_another_fortezza_are_refused(tmp_path) -> None:
    """A worker importing another Fortezza (here: one whose version says 0.0.0)."""
    other = tmp_path / "other"
    shutil.copytree(Path(__file__).parents[2] / "fortezza", other / "fortezza")
    init = other / "fortezza" / "__init__.py"
    init.write_text(init.read_text().replace('__version__ = "', '__version__ = "0.0.0+'))
    env = {**os.environ, "PYTHONPATH": f"{other}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    with (
        _dask_cli_cluster(n_workers=1, env=env) as address,
        distributed.Client(address) as c,
        pytest.raises(UserError, match=r"runs Fortezza 0\.0\.0"),
    ):
        check_workers(c, [tmp_path])


def test_workers_with_edited_fortezza_code_are_refused(tmp_path) -> None:
    """Same version, one source line changed (an edited checkout on the worker)."""
    other = tmp_path / "other"
    shutil.copytree(Path(__file__).parents[2] / "fortezza", other / "fortezza")
    io = other / "fortezza" / "io.py"
    io.write_text(io.read_text() + "\n# edited on the worker\n")
    env = {**os.environ, "PYTHONPATH": f"{other}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    with (
        _dask_cli_cluster(n_workers=1, env=env) as address,
        distributed.Client(address) as c,
        pytest.raises(UserError, match="other Fortezza code"),
    ):
        check_workers(c, [tmp_path])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _dask_cli_cluster:  # noqa: N801 (used as a context manager)
    """`dask scheduler` and `dask worker` started as separate commands, stopped after."""

    def __init__(
        self,
        n_workers: int,
        env: dict[str, str] | None = None,
        worker_prefix: tuple[str, ...] = (),
    ) -> None:
        self.n_workers = n_workers
        self.env = env or dict(os.environ)
        self.worker_prefix = worker_prefix
        """Command line the `dask worker` command runs under (e.g. in a namespace)."""
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> str:
        port = _free_port()
        address = f"tcp://127.0.0.1:{port}"
        try:
            self._up(address, port)
        except BaseException:
            self.__exit__()
            raise
        return address

    def _up(self, address: str, port: int) -> None:
        self._start(
            "scheduler", "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"
        )
        for _ in range(self.n_workers):
            self._start(
                "worker",
                address,
                "--nthreads",
                "1",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
                prefix=self.worker_prefix,
            )
        with distributed.Client(address, timeout=60) as c:
            c.wait_for_workers(self.n_workers, timeout=120)

    def _start(self, *args: str, prefix: tuple[str, ...] = ()) -> None:
        self.procs.append(
            subprocess.Popen(
                [*prefix, *_dask_cmd(), *args],
                env=self.env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )

    def __exit__(self, *exc: object) -> None:
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _dask_cmd() -> list[str]:
    dask = Path(sys.executable).with_name("dask")
    assert dask.exists(), f"{dask}: the `dask` command is not installed"
    return [str(dask)]


def _hiding(path: Path) -> tuple[str, ...]:
    """A command prefix that runs its command with an empty folder mounted over `path`
    (a private mount namespace: the command cannot see what the driver has there), or
    () when this machine does not allow unprivileged namespaces."""
    prefix = ("unshare", "-Urm", "sh", "-c", f'mount -t tmpfs none "{path}" && exec "$@"', "-")
    try:
        ok = subprocess.run([*prefix, "test", "!", "-e", str(path / "site.toml")], timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return ()
    return prefix if ok.returncode == 0 else ()


def test_workers_without_the_drivers_disk_get_their_inputs_shipped(one_epoch) -> None:
    """A worker that cannot see the site folder (an empty folder is mounted over it in
    the worker's own mount namespace): refused without --ship-inputs, and with it the
    tasks (marker epochs, close-ups) carry their files and the outputs equal the local
    run's."""
    site, local = one_epoch
    prefix = _hiding(site.root)
    if not prefix:
        pytest.skip("`unshare -Urm` (unprivileged mount namespaces) is not allowed here")
    _forget_later(site)
    with _dask_cli_cluster(n_workers=1, worker_prefix=prefix) as address:
        with distributed.Client(address) as c, pytest.raises(UserError, match="--ship-inputs"):
            check_workers(c, [site.root])
        cracks(site, force=True, show_progress=False)
        local_cracks = _crack_outputs(site)
        with connect(address, [site.root], ship_inputs=True):
            markers(site, show_progress=False)
            cracks(site, force=True, show_progress=False)
    assert _same(_outputs(site), local)
    assert _same(_crack_outputs(site), local_cracks)
    assert not list(site.root.rglob(".*.tmp-*")), "half-written files left"


def test_ship_inputs_needs_a_scheduler(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fortezza.cli import main

    (tmp_path / "site.toml").write_text('name = "x"\n')
    assert main(["process", str(tmp_path), "--ship-inputs"]) == 2
    assert "needs a Dask scheduler" in capsys.readouterr().err


def test_an_object_storage_url_is_refused_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    """Site folders are file-system paths: a bucket URL says so (docs/distributed.md)."""
    from fortezza.cli import main

    assert main(["process", "s3://bucket/site"]) == 2
    err = capsys.readouterr().err
    assert "object storage is not supported" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_separate_dask_commands_match_the_local_run(two_epochs) -> None:
    """`fortezza process --only markers --scheduler` through `dask scheduler` + 2 workers."""
    site, local = two_epochs
    _forget_later(site)
    with _dask_cli_cluster(n_workers=2) as address:
        cli = subprocess.run(
            [
                sys.executable,
                "-m",
                "fortezza.cli",
                "process",
                str(site.root),
                "--only",
                "markers",
                "--scheduler",
                address,
            ],  # fmt: skip
            capture_output=True,
            text=True,
            timeout=900,
        )
    assert cli.returncode == 0, cli.stderr[-2000:]
    assert _same(_outputs(site), local)


@pytest.mark.parametrize(
    ("sites", "delay_s"),
    [("one_epoch", 0.0), pytest.param("two_epochs", 2.0, marks=pytest.mark.slow)],
)
def test_a_killed_worker_costs_only_its_tasks(sites, delay_s, cluster, request) -> None:
    """The worker of the first task killed (SIGKILL) `delay_s` after the task reached it:
    Dask runs the task again on the other worker, the step completes, its outputs are
    the local run's and nothing is half-written. Default: one epoch, killed at once
    (the task is always lost); slow: two epochs, killed 2 s into a task."""
    site, local = request.getfixturevalue(sites)
    _forget_later(site)
    killed: list[int] = []

    def kill_one_busy_worker() -> None:
        with distributed.Client(cluster.scheduler_address) as c:
            for _ in range(3000):
                busy = [w for w, tasks in c.processing().items() if tasks]
                if busy:
                    pid = c.run(os.getpid, workers=[busy[0]])[busy[0]]
                    time.sleep(delay_s)  # mid-task
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
                time.sleep(0.05)

    killer = threading.Thread(target=kill_one_busy_worker)
    with connect(cluster.scheduler_address, [site.root]) as client:
        killer.start()
        markers(site, show_progress=False)
        killer.join()
        assert client is not None
        client.wait_for_workers(2, timeout=120)  # the nanny restarts it, for the next tests
    assert killed, "no worker was busy: nothing was killed"
    assert _same(_outputs(site), local)
    assert not list(site.root.rglob(".*.tmp-*")), "half-written files left"


def test_every_site_is_checked_before_any_work(
    processed_site: SiteFolder, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`fortezza process A B`: B missing → one line, and nothing of A is touched."""
    from fortezza.cli import main

    site = _small_site(processed_site, tmp_path / "site", [])
    before = {p: p.stat().st_mtime_ns for p in site.root.rglob("*") if p.is_file()}
    code = main(["process", str(site.root), str(tmp_path / "nowhere")])
    assert code == 2
    assert "nowhere" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in site.root.rglob("*") if p.is_file()} == before
