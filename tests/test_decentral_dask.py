"""The partitioned decentralized simulation (swarm_fg.decentral.partition / cell / cell_radio and
swarm_fg.app.decentral_dask): partitions, packets crossing only at partition edges, the cell radio
against the global radio model, agreement with the in-process runner on Dask, bad input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from swarm_fg.app.decentral_dask import run_partitioned
from swarm_fg.core.errors import InputError
from swarm_fg.decentral.cell_radio import CellRadio, unit_hash, unit_hash_array
from swarm_fg.decentral.partition import bisect_partition, edge_routes, partition_members
from swarm_fg.decentral.runner import run_decentral
from swarm_fg.sim import SimSettings, simulate
from swarm_fg.sim.radio import Packet, Radio, RadioSettings


def _positions(n: int, seed: int, size: float = 10.0) -> dict[int, tuple[float, float]]:
    rng = np.random.default_rng(seed)
    return {int(i) + 2: (float(x), float(y)) for i, (x, y) in enumerate(rng.uniform(-size, size, (n, 2)))}


@pytest.mark.parametrize("parts", [1, 2, 3, 7])
def test_bisection_puts_every_robot_in_one_compact_partition_of_near_equal_size(parts):
    pos = _positions(200, parts)
    a = bisect_partition(pos, parts)
    assert sorted(a) == sorted(pos) and set(a.values()) == set(range(parts))
    sizes = [len(m) for m in partition_members(a).values()]
    assert max(sizes) - min(sizes) <= 1
    if parts == 2:  # one straight cut: the halves' extents along the cut axis do not overlap
        xy = {p: np.array([pos[r] for r in m]) for p, m in partition_members(a).items()}
        axis = int(np.argmax(np.ptp(np.array(list(pos.values())), axis=0)))
        lo, hi = sorted(xy.values(), key=lambda v: v[:, axis].mean())
        assert lo[:, axis].max() <= hi[:, axis].min()


def test_edge_routes_name_exactly_the_partitions_within_reach():
    pos = _positions(150, 5)
    a = bisect_partition(pos, 4)
    reach = 1.5
    routes = edge_routes(pos, a, reach)
    for r, (x, y) in pos.items():
        want = sorted({a[q] for q, (u, v) in pos.items() if a[q] != a[r] and np.hypot(u - x, v - y) <= reach})
        assert list(routes.get(r, ())) == want, r
    assert 0 < len(routes) < len(pos)  # only the robots at the edges


def test_unit_hash_scalar_and_array_agree_and_look_uniform():
    keys = np.arange(5000)
    u = unit_hash_array(7, 1, keys, 3)
    assert all(abs(u[i] - unit_hash(7, 1, int(k), 3)) < 1e-15 for i, k in enumerate(keys[:200]))
    assert 0.0 <= u.min() and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.02  # 5000 draws: sd 0.004
    assert unit_hash(1, 2) != unit_hash(2, 1)


def _random_traffic(seed: int, n_robots: int = 12, n_packets: int = 300):
    rng = np.random.default_rng(seed)
    pos = {int(i): tuple(rng.uniform(0, 4, 2)) for i in range(1, n_robots + 1)}
    packets = [
        Packet(float(rng.uniform(0, 0.2)), int(rng.integers(1, n_robots + 1)), bytes(int(rng.integers(10, 64))))
        for _ in range(n_packets)
    ]
    return pos, packets


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cell_radios_of_a_split_swarm_deliver_what_the_global_radio_delivers(seed):
    settings = RadioSettings(range_m=1.5, fade_m=0.0)
    pos, packets = _random_traffic(seed)
    glob = Radio(settings)
    glob.send(packets, pos)
    want = sorted((d.receiver, d.packet.sender, round(d.t_s, 12)) for d in glob.poll(1.0))
    a = bisect_partition(pos, 3)
    members = partition_members(a)
    routes = edge_routes(pos, a, settings.range_m)
    cells = {p: CellRadio(m, settings) for p, m in members.items()}
    sent = {}
    for p, m in members.items():
        reqs = [(pk.t_s, pk.sender, 0, k, pk.payload) for k, pk in enumerate(packets) if pk.sender in m]
        sent[p] = cells[p].transmit(reqs, {r: pos[r] for r in m})
    for p, txs in sent.items():
        for q in cells:
            if q != p:
                cells[q].hear([tx for tx in txs if q in routes.get(tx.sender, ())])
    got = sorted((d.receiver, d.sender, round(d.t_s, 12)) for c in cells.values() for d in c.poll(1.0))
    assert got == want
    assert len(want) > 100 and glob.stats["collision"] > 0  # the traffic exercises collisions
    for k in ("sent", "delivered", "collision", "half_duplex"):
        assert sum(c.stats[k] for c in cells.values()) == glob.stats[k], k


def _views_equal(a, b) -> float:
    assert [(v.t, v.observer) for v in a.views] == [(v.t, v.observer) for v in b.views]
    worst = 0.0
    for va, vb in zip(a.views, b.views):
        assert set(va.entries) == set(vb.entries)
        for j in va.entries:
            worst = max(worst, float(np.max(np.abs(va.entries[j][1] - vb.entries[j][1]))))
    return worst


def test_partitioned_on_two_dask_workers_agrees_with_the_in_process_runner():
    distributed = pytest.importorskip("distributed")
    sim = simulate(SimSettings("flock", 6, 8.0, seed=3))
    radio = RadioSettings(range_m=1.0, fade_m=0.0)  # no random draws: both radios deliver the same
    ref = run_decentral(sim, radio=radio, seed=4)
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=False,
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": ":0"},
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        got, counters = run_partitioned(sim, client=client, radio=radio, seed=4)
    assert counters.partitions == 2 and counters.workers == 2
    assert counters.cross_packets > 0
    assert sum(len(v.entries) > 1 for v in ref.views) > 20  # robots have heard of others
    assert _views_equal(ref, got) < 1e-9
    for k in ("sent", "delivered", "collision", "half_duplex", "loss"):
        assert got.radio_stats[k] == ref.radio_stats[k], k


def test_results_do_not_depend_on_the_partitioning_with_loss_and_fading():
    sim = simulate(SimSettings("flock", 5, 6.0, seed=2))
    radio = RadioSettings(range_m=1.0, fade_m=0.5, loss_rate=0.2)
    one, c1 = run_partitioned(sim, 1, serial=True, radio=radio, seed=1)
    three, c3 = run_partitioned(sim, 3, serial=True, radio=radio, seed=1)
    assert c1.cross_packets == 0 and c3.cross_packets > 0
    assert one.radio_stats["loss"] > 0
    assert one.radio_stats == three.radio_stats
    assert _views_equal(one, three) < 1e-9


def test_bad_input_is_one_line_errors():
    sim = simulate(SimSettings("flock", 3, 2.0, seed=1))
    with pytest.raises(InputError, match="partitions"):
        run_partitioned(sim, 4, serial=True)
    with pytest.raises(InputError, match="partitions must be >= 1"):
        bisect_partition({1: (0.0, 0.0)}, 0)
    with pytest.raises(InputError, match="finite"):
        bisect_partition({1: (0.0, float("nan")), 2: (1.0, 0.0)}, 2)
    with pytest.raises(InputError, match="unknown decentralized method"):
        run_partitioned(sim, 1, serial=True, method="nope")
    with pytest.raises(InputError, match="workers"):
        run_partitioned(sim, workers=0)
    with pytest.raises(InputError, match="view period"):
        run_partitioned(sim, 1, serial=True, view_every_s=0.0)
    from swarm_fg.core.events import RobotInfo, RunConfig
    from swarm_fg.sim.settings import SimResult

    too_many = SimResult(RunConfig(robots=tuple(RobotInfo(i) for i in range(2, 256))), [])
    with pytest.raises(InputError, match="at most 253 robots"):  # one-byte ids in the peer layout
        run_partitioned(too_many, 1, serial=True)
    with pytest.raises(InputError, match="not in this partition"):
        CellRadio([1]).transmit([(0.0, 2, 0, 0, b"x")], {2: (0.0, 0.0)})
    res = subprocess.run(
        [sys.executable, "-m", "swarm_fg.cli.main", "simulate-decentral", "--robots", "3", "--partitions", "4"],
        capture_output=True,
        text=True,
    )
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode != 0 and len(lines) == 1 and "--partitions 4 is more than --robots 3" in lines[0]


def test_cli_serial_run_writes_the_summary(tmp_path):
    out = tmp_path / "scale.json"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm_fg.cli.main",
            "simulate-decentral",
            "--robots",
            "4",
            "--duration",
            "3",
            "--serial",
            "--partitions",
            "2",
            "--view-every",
            "1",
            "--warmup",
            "0",
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    import json

    s = json.loads(out.read_text())
    assert s["decentral_scale"]["robots"] == 4 and s["counters"]["partitions"] == 2
    assert s["counters"]["cross_payload_bytes"] > 0 and s["decentral_scale"]["real_time_factor"] > 0


def test_stacked_factor_messages_equal_the_per_factor_loop_during_a_run(monkeypatch):
    import swarm_fg.decentral.gbp as gbp
    from swarm_fg.decentral import gbp_batch

    worst = {"eta": 0.0, "lam": 0.0}
    calls = [0]

    def checked(node):
        got, want = gbp_batch.factor_messages(node), gbp_batch.factor_messages_loop(node)
        assert list(got) == list(want)
        for (fid, k), m in want.items():
            p = node.point(k)
            g = got[(fid, k)]
            scale = 1.0 + float(np.max(np.abs(m.eta_about(p))))
            worst["eta"] = max(worst["eta"], float(np.max(np.abs(g.eta_about(p) - m.eta_about(p)))) / scale)
            worst["lam"] = max(
                worst["lam"], float(np.max(np.abs(g.lam - m.lam))) / (1.0 + float(np.max(np.abs(m.lam))))
            )
        calls[0] += 1
        return got

    monkeypatch.setattr(gbp, "factor_messages", checked)
    run_decentral(simulate(SimSettings("flock", 5, 8.0, seed=1)), seed=1)
    assert calls[0] > 50
    # measured: eta 3.1e-6 (ill-conditioned messages near the pseudo-inverse's cutoff), lam 6e-14
    assert worst["eta"] < 1e-4 and worst["lam"] < 1e-9, worst
