"""The README's five-minute tour, runnable as it stands: ``python examples/tour.py``."""

# --- 1. Write a block: a pendulum, theta'' = -(g/L) sin(theta) - c theta' + torque ----------
from math import sin

import blocksim as bs
from blocksim import Block, Port
from blocksim.library import Gain, Step, Sum


class Pendulum(Block):
    """A damped pendulum driven by a torque input."""

    def __init__(self, g_over_L: float = 9.81, c: float = 0.5, theta0: float = 0.0):
        super().__init__(
            inputs={"torque": Port((), unit="1/s^2")},
            outputs={"theta": Port((), unit="rad", reads=())},  # state only: no feedthrough
            n_states=2, x0=[theta0, 0.0], state_names=("theta", "omega"),
            params={"g_over_L": g_over_L, "c": c},
        )

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return x[1], -p[0] * sin(x[0]) - p[1] * x[1] + u[0]


# --- 2. Check it alone with the block harness --------------------------------------------------
from blocksim.testing import check_block  # noqa: E402

check_block(Pendulum())  # shapes, purity, declared feedthrough

# --- 3. Build a diagram in Python: a proportional controller holding 0.3 rad -----------------
d = bs.Diagram("pendulum_loop")
d.add("ref", Step(t_step=1.0, final=0.3))
d.add("err", Sum("+-"))
d.add("kp", Gain(20.0))
d.add("plant", Pendulum())
d.connect_all(["ref.y -> err.u1", "plant.theta -> err.u2", "err.y -> kp.u",
               "kp.y -> plant.torque"])
model = d.build()  # checks ports, shapes, units, loops; compiles the execution plan
print(model.summary())

# --- 4. Run, look at the result, save it, plot it ----------------------------------------------
res = bs.simulate(model, 10.0, solver="rk4", dt=1e-3, log_dt=0.01)
print(f"theta(10 s) = {res['plant.theta'][-1]:.4f} rad, "
      f"{res.meta['n_rhs']} RHS evaluations in {res.meta['wall_time']:.2f} s")
res.save("/tmp/pendulum.npz")
res.to_csv("/tmp/pendulum.csv")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
ax = res.plot("ref.y", "plant.theta")
ax.figure.savefig("/tmp/pendulum.png")

# --- 5. Trim and linearise at the operating point ----------------------------------------------
op = bs.find_operating_point(model, t=2.0)  # after the step: 20 (0.3 - theta) = g/L sin(theta)
print(f"equilibrium theta = {op.x[0]:.4f} rad (residual {op.residual:.1e})")
sys = bs.linearize(model, op.x, t=2.0, inputs=["plant.torque"], outputs=["plant.theta"])
print("poles of the loop at the equilibrium:", sys.poles())  # a control.StateSpace
