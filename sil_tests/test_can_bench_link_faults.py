"""The motor drive's bench-link input (susp_hil.h) over vcan: malformed PowerModel/PowerSense frames
and a cycle without the model end the drive with exit status 5 (bench protocol error), never a
crash or a cycle run on garbage; a well-formed exchange is answered with one PowerActuate.

The frames are built here with struct from the layout documented in susp_hil.h, not with the
plant node's code."""

from __future__ import annotations

import json
import os
import shlex
import sys

import numpy as np
import pytest

from codegen import emit
from codegen.canbus import dbc, uml, vcan
from codegen.canbus.nodes import build_nodes
from codegen.params import load

pytestmark = [pytest.mark.vcan]

P = load(None)

INNER = r'''
import json, socket, struct, subprocess, sys
drive, out, n_sub = sys.argv[1], sys.argv[2], int(sys.argv[3])
SENSE, ACT, MODEL, DONE, END = 0x300, 0x301, 0x302, 0x7F1, 0x7F3

def fd(can_id, data):
    return struct.pack("=IBBBB64s", can_id, len(data), 0, 0, 0, data)

def parts(can_id, cycle, stream, part_override=None):
    out = []
    for p in range(-(-len(stream) // 56)):
        chunk = stream[56 * p:56 * (p + 1)]
        idx = p if part_override is None else part_override
        out.append(fd(can_id, struct.pack("<IBBH", cycle, idx, 0, 0) + chunk + bytes(56 - len(chunk))))
    return out

model = parts(MODEL, 0xFFFFFFFF, struct.pack("<%dd" % (2 * (n_sub - 1)), *([0.0] * (2 * (n_sub - 1)))))
sense = parts(SENSE, 0, struct.pack("<%dd" % (2 * n_sub + 1), *([0.0] * (2 * n_sub)), 48.0))
done = struct.pack("=IB3x8s", DONE, 4, struct.pack("<I", 0))
end = struct.pack("=IB3x8s", END, 4, bytes(4))
cases = {
    "ok": (model + sense, [done, end]),
    "short_frame": ([fd(SENSE, bytes(8))], []),
    "part_out_of_range": (parts(SENSE, 0, bytes(56), part_override=9), []),
    "model_wrong_cycle": (parts(MODEL, 7, bytes(56)), []),
    "unknown_bench_id": ([fd(0x305, bytes(64))], []),
    "cycle_without_model": (sense, [done]),
    "sense_cycle_mismatch": (model + sense, [struct.pack("=IB3x8s", DONE, 4, struct.pack("<I", 3))]),
}
res = {}
for name, (hil_frames, veh_frames) in cases.items():
    p = subprocess.Popen([drive, "--bus", "vcan0", "--hil", "vcan1", "--idle-timeout-ms", "3000"],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    h = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    h.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FD_FRAMES, 1)
    h.bind(("vcan1",))
    h.settimeout(5.0)
    v = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    v.bind(("vcan0",))
    for f in hil_frames:
        h.send(f)
    for f in veh_frames:
        v.send(f)
    rc = p.wait(timeout=30)
    actuate = []
    h.setblocking(False)
    while True:
        try:
            fr = h.recv(72)
        except BlockingIOError:
            break
        if struct.unpack_from("=I", fr)[0] == ACT:
            actuate.append(list(struct.unpack_from("<IBB", fr, 8)) + [struct.unpack_from("<d", fr, 16)[0]])
    res[name] = {"rc": rc, "actuate": actuate}
    h.close(); v.close()
open(out, "w").write(json.dumps(res))
'''


def test_malformed_bench_frames_stop_the_drive_with_status_5(tmp_path):
    reason = vcan.unavailable_reason()
    if reason:
        pytest.fail(reason, pytrace=False)
    net = dbc.network(P)
    # UBSan (abort on the first finding): the malformed frames must not reach undefined behaviour
    # either (ASan cannot map its shadow memory inside user-mode-linux)
    nodes = build_nodes(net, emit.build(P, "S1"), tmp_path / "nodes", sanitize="undefined")
    (tmp_path / "inner.py").write_text(INNER)
    out = tmp_path / "res.json"
    py = os.path.realpath(sys.executable)
    argv = [py, str(tmp_path / "inner.py"), str(nodes.drive), str(out), str(net.substeps)]
    if vcan.backend() == "uml":
        r = uml.run(" ".join(shlex.quote(a) for a in argv), timeout=150)
        assert r.returncode == 0 and out.exists(), r.output[-2000:]
    else:
        import subprocess
        buses = vcan.host_bus_names()
        vcan.create_host_buses(buses)
        try:
            names = list(buses)
            argv_host = [a.replace("vcan0", names[0]).replace("vcan1", names[1]) for a in argv]
            subprocess.run(argv_host, check=True, timeout=150)
        finally:
            vcan.delete_host_buses(buses)
    res = json.loads(out.read_text())
    # the well-formed exchange: one cycle run, answered with the actuate parts of cycle 0 ...
    ok = res["ok"]
    assert ok["rc"] == 0
    n_parts = -(-(9 * net.substeps + 8) // 56)
    assert [a[:2] for a in ok["actuate"]] == [[0, p] for p in range(n_parts)]
    # ... carrying a finite voltage
    assert np.isfinite(ok["actuate"][0][3])
    for name in ("short_frame", "part_out_of_range", "model_wrong_cycle", "unknown_bench_id",
                 "cycle_without_model", "sense_cycle_mismatch"):
        assert res[name]["rc"] == 5, (name, res[name])
        assert res[name]["actuate"] == [], name          # nothing was applied or answered
