"""Writes scenarios/teleop/*.toml (kept in the repo as scenarios/teleop/_generate.py)."""
from pathlib import Path
import math

HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path("scenarios/teleop")

def scenario(name, title, coupling, delay, *, comment, stop=20.0, wall=None, operator=None,
             loss=None, extra_master="", plots=True, short=None):
    d = delay if isinstance(delay, str) else repr(float(delay))
    op = operator or '{ mode = "force", F0 = [2.0, 0.0], t0 = 0.5, duration = 1.0, gravity = true }'
    slave_par = f'coupling = "{coupling}", b = 2.0, K = 50.0, B = 5.0, kp = 20.0, kd = 2.0'
    if wall is not None:
        slave_par += f", wall_x = {wall}, k_wall = 5000.0, b_wall = 50.0"
    master_par = f'coupling = "{coupling}", b = 2.0, kp = 20.0, kd = 2.0, slave_plant = "slave", slave_controller = "slave_ctl", d1 = 0.5, d2 = 0.5' + extra_master
    lossline = f"\nloss = {loss}" if loss else ""
    plot = ""
    short = short or title
    if plots:
        plot = f'''plots = [
  {{ name = "positions", signals = ["master.q1", "slave.q1", "master.q2", "slave.q2"], title = "{short}: joint angles [rad]" }},
  {{ name = "forces", signals = ["master_ctl.chi[0]", "master_ctl.chi[1]", "slave_ctl.chi[0]", "slave_ctl.chi[1]"], title = "{short}: coupling torques [N.m]" }},
  {{ name = "operator", signals = ["operator.F[0]", "operator.F[1]"], title = "{short}: operator force on the master's end point [N]" }},
  {{ name = "energy", signals = ["master.V", "slave.V", "master_ctl.Ech", "slave_ctl.Ech"], title = "{short}: storages V, channel energy per end [J]" }},
''' + ("""  { name = "wall", signals = ["operator.F[0]", "slave_ctl.F_c[0]"], title = "operator force vs wall contact force, x [N]" },
  { name = "tip_x", signals = ["master.x", "slave.x", "operator.xh[0]"], title = "end points x: master, slave, hand [m] (wall at 1.1 m)" },
""" if wall is not None else "") + "]\n"
    text = f'''# {title}
{comment}
description = "{title}"

[simulation]
stop_time = {stop}
step = 0.001
seed = 1
{plot}
[[plant]]
name = "master"
fmu = "arm2"
parameters = {{ d1 = 0.5, d2 = 0.5 }}     # joint damping (N.m.s/rad)
start = {{ q1 = 0.0, q2 = 1.5707963267948966 }}

[[plant]]
name = "slave"
fmu = "arm2"
parameters = {{ d1 = 0.5, d2 = 0.5 }}     # joint damping (N.m.s/rad)
start = {{ q1 = 0.0, q2 = 1.5707963267948966 }}

[[controller]]
name = "operator"
plugin = "operator"
plant = "master"
parameters = {op}

[[controller]]
name = "master_ctl"
plugin = "teleop_master"
plant = "master"
process = true          # runs in-process unless --carrier zenoh|can
parameters = {{ {master_par} }}

[[controller]]
name = "slave_ctl"
plugin = "teleop_slave"
plant = "slave"
process = true
parameters = {{ {slave_par} }}

# connection.0 and connection.1 are the network between the two sides: --set connection.0.delay=...
[[connection]]
from = "master_ctl.w_out"
to = "slave_ctl.w_in"
delay = {d}{lossline}

[[connection]]
from = "slave_ctl.w_out"
to = "master_ctl.w_in"
delay = {d}{lossline}

[[connection]]
from = ["master.q1", "master.q2"]
to = "operator.q"

[[connection]]
from = ["master.dq1", "master.dq2"]
to = "operator.dq"

[[connection]]
from = "operator.tau"
to = "master_ctl.tau_h"

[[connection]]
from = ["master.q1", "master.q2"]
to = "master_ctl.q"

[[connection]]
from = ["master.dq1", "master.dq2"]
to = "master_ctl.dq"

[[connection]]
from = "master_ctl.tau"
to = ["master.tau1", "master.tau2"]

[[connection]]
from = ["slave.q1", "slave.q2"]
to = "slave_ctl.q"

[[connection]]
from = ["slave.dq1", "slave.dq2"]
to = "slave_ctl.dq"

[[connection]]
from = "slave_ctl.tau"
to = ["slave.tau1", "slave.tau2"]
'''
    (HERE / f"{name}.toml").write_text(text)

C = "# Two arm2 arms at q = (0, π/2); the operator pushes the master's end point with a 2 N sin² pulse (1 s)."
for cp, label in (("wave", "scattering (wave variables, b = 2)"), ("naive", "naive PD on delayed positions (kp = 20, kd = 2)"),
                  ("matched", "wave variables with a matched slave termination")):
    for tag, d in (("100ms", 0.1), ("1s", 1.0)):
        scenario(f"{cp}_{tag}", f"{label}, delay {tag}", cp, d, short=f"{cp}, {tag}",
                 comment=C + "\n# Other delays: --set connection.0.delay=D --set connection.1.delay=D (docs/teleoperation.md).")
scenario("wave_jitter", "scattering with jittered delay (mean 100 ms, std 20 ms)", "wave",
         '{ model = "jitter", mean = 0.1, std = 0.02, min = 0.05, max = 0.2 }', short="wave, jitter",
         comment=C + "\n# Jitter: receivers hold stale waves, so the channel is no longer exactly lossless; the ledger shows it.")
scenario("wave_loss", "scattering with 10 % Bernoulli loss, delay 100 ms", "wave", 0.1, short="wave, 10 % loss", loss='{ model = "bernoulli", p = 0.1 }',
         comment=C + "\n# Loss: a lost wave is replaced by the held last one (hold policy), which can create energy.")
W = '{ mode = "spring", k_h = 200.0, b_h = 20.0, amplitude = [0.3, 0.0], t0 = 0.5, duration = 2.0, gravity = true }'
scenario("wave_wall", "scattering, 100 ms delay, slave pressing on a wall at x = 1.1 m", "wave", 0.1, wall=1.1, operator=W, short="wave 100 ms, wall",
         extra_master=", wall_after = 6.0",
         comment="# The operator's hand moves 0.3 m in +x (a spring k_h = 200 N/m to the hand); the slave meets a wall at x = 1.1 m.\n# Force tracking: operator force vs contact force over t >= 6 s (metrics.teleop.wall).")
