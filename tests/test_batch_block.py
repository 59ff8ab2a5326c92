"""A Python batch stepped from inside the compiled loop gathers its ports from the C
links' held values in one block (cosim.kernel `_alloc_held`, cosim.batch `bind_block`):
vector ports, links that have delivered nothing yet (initial history "none") and the
held values as the C side overwrites them give the Python loop's bytes."""

from __future__ import annotations

import numpy as np
import pytest

from test_compiled_network import ARM, OSC, assert_same, both_engines

# the shipped law as a user's plug-in: not compiled in C, so stepped as a Python batch
USER_SYNC = '''
from cosim.controllers.nonlinear_sync import NonlinearSync


class UserSync(NonlinearSync):
    "nonlinear_sync, stepped in Python"
'''


def _batched(tmp_path, text):
    (tmp_path / "usersync.py").write_text(USER_SYNC)
    return text.replace("[agents.graph]", "batch = true\n\n[agents.graph]")


@pytest.mark.parametrize("history,delay", [("none", 0.005), ("hold_initial", 0.003), ("zero", 0.0)])
def test_vector_ports_of_a_python_batch_in_the_compiled_loop(tmp_path, history, delay):
    py, cc = both_engines(tmp_path, _batched(tmp_path, ARM), stop=0.1, law="usersync:UserSync",
                          params='{ chi = "sin", K = 3.0 }', output='["dq1", "dq2"]',
                          topology="complete", history=history, delay=delay)
    assert_same(py, cc)
    assert "batch" in cc.run["controllers"]["c1"] and cc.run["engine_reason"] is None


def test_the_batch_reads_the_block_the_c_links_write(tmp_path, monkeypatch):
    """Every tick, what the batch gathers from the block equals the per-link gathering
    (`port_buffers` over each link's held value and has-held flag)."""
    from cosim import batch, kernel
    seen = []
    bind = kernel.CompiledLoop._bind_python

    def spy(self):
        bind(self)
        for g, _, _ in self._groups:
            read = g._read_block

            def checked(read=read, g=g, held=self._held, links=self.m.slot_links):
                got = read()
                flat = [li for name in g.names for li in links[self.m.cidx[name]]]
                want = batch.port_buffers(g.layout, [[held[flat[i]].held for i in p.flat]
                                                     for p in g.layout.ports], None)
                for name, (buf, present) in want.items():
                    assert np.array_equal(got[name][1], present)
                    assert got[name][0].tobytes() == buf.tobytes()
                seen.append(int(got["nbr"][1].sum()))
                return got
            g._read_block = checked
    monkeypatch.setattr(kernel.CompiledLoop, "_bind_python", spy)
    py, cc = both_engines(tmp_path, _batched(tmp_path, OSC), stop=0.05, law="usersync:UserSync",
                          params='{ chi = "tanh", K = 1.5 }', topology="complete", history="none",
                          delay=0.013)
    assert_same(py, cc)
    # 4 agents × 3 neighbours: nothing before the first arrival at 13 ms, all of it after
    assert seen[0] == 0 and seen[-1] == 12 and len(seen) == 50
