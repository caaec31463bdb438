"""``uavarm view``: the robot in a browser, through Pinocchio's ``MeshcatVisualizer``.

The model comes from its URDF (:class:`~uavarm.model.AerialManipulator`); where the URDF has no
visual geometry (the shipped variants have none) it is drawn with primitive shapes placed from
the model's own kinematics: a box for the body, a cylinder per rotor pair and one per arm link
(from each joint to the next, or to the EE), a sphere at the EE. A recorded run
(:func:`uavarm.animate.load_run`) is played from its states, in a loop, at its own pace.

The meshcat server (its ZeroMQ bridge and the web page) runs in this process; the web page
listens on 127.0.0.1 only (``host`` to choose another address: meshcat's own server would listen
on every interface, whatever host it is given), at the port asked for, and the ZeroMQ bridge on
127.0.0.1 always; the viewer needs the optional extra ``view`` (``uv sync --extra view``):
meshcat pulls in IPython, pyzmq, tornado and pyngrok, which the default install leaves out.
"""

from __future__ import annotations

import asyncio
import errno
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from uavarm.errors import UavarmError
from uavarm.model import AerialManipulator

LINK_RADIUS = 0.02  # [m] the arm links' cylinders
#: RGBA of the primitive shapes (the test looks for the links' orange).
COLORS = {"body": (0.12, 0.23, 0.45, 1.0), "rotor": (0.3, 0.3, 0.3, 1.0),
          "link": (1.0, 0.5, 0.05, 1.0), "ee": (0.58, 0.0, 0.83, 1.0)}


class ViewerError(UavarmError):
    """The viewer cannot start (no meshcat, a port in use)."""


def _rotation_z_to(d: np.ndarray) -> np.ndarray:
    """A rotation that takes +z onto the direction ``d``."""
    n = float(np.linalg.norm(d))
    if n < 1e-12:
        return np.eye(3)
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), d / n).matrix()


def primitive_geometry(robot: AerialManipulator) -> pin.GeometryModel:
    """Primitive shapes for ``robot`` attached to its joints (module docstring)."""
    import coal

    model = robot.model
    data = model.createData()
    q0 = pin.neutral(model)
    pin.forwardKinematics(model, data, q0)
    pin.updateFramePlacements(model, data)
    geom = pin.GeometryModel()

    def add(name: str, joint: int, placement: pin.SE3, shape, color) -> None:
        obj = pin.GeometryObject(name, joint, placement, shape)
        obj.meshColor = np.array(color)
        geom.addGeometryObject(obj)

    b = robot.base_joint_id
    r = robot.thrust.rotor_arm
    add("body", b, pin.SE3.Identity(), coal.Box(r, 0.12, 0.06), COLORS["body"])
    bar = pin.SE3(_rotation_z_to(np.array([1.0, 0.0, 0.0])), np.zeros(3))
    add("rotor_arms", b, bar, coal.Cylinder(0.01, 2 * r), COLORS["rotor"])
    for name, x in (("rotor_front", r), ("rotor_rear", -r)):
        add(name, b, pin.SE3(np.eye(3), np.array([x, 0.0, 0.03])), coal.Cylinder(0.07, 0.01),
            COLORS["rotor"])
    ends = [data.oMi[j].translation for j in robot.arm_joint_ids[1:]]
    ends.append(data.oMf[robot.ee_frame_id].translation)
    for k, (jid, end) in enumerate(zip(robot.arm_joint_ids, ends, strict=True)):
        o = data.oMi[jid]
        p1 = o.actInv(end)  # the link's end in the joint's own frame
        mid = pin.SE3(_rotation_z_to(p1), 0.5 * p1)
        add(f"link{k + 1}", jid, mid, coal.Cylinder(LINK_RADIUS, float(np.linalg.norm(p1))),
            COLORS["link"])
        add(f"joint{k + 1}", jid, pin.SE3.Identity(), coal.Sphere(1.6 * LINK_RADIUS),
            COLORS["rotor"])
    last = robot.arm_joint_ids[-1]
    add("ee", last, pin.SE3(np.eye(3), data.oMi[last].actInv(ends[-1])),
        coal.Sphere(0.035), COLORS["ee"])
    return geom


#: Where the web page listens unless asked otherwise: this machine only.
LOOPBACK = "127.0.0.1"


def check_port(port: int, host: str = LOOPBACK) -> None:
    """Fail with one line when ``port`` on ``host`` is not free or ``host`` is no address of
    this machine.

    Raises
    ------
    ViewerError
        When the port is out of range or in use, or the host cannot be bound.
    """
    if not 1 <= port <= 65535:
        raise ViewerError(f"--port must be in [1, 65535], got {port}")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ViewerError(f"port {port} on {host} is in use; give another with "
                                  f"--port") from None
            raise ViewerError(f"--host {host}: cannot listen there ({exc.strerror or exc})"
                              ) from None


class Viewer:
    """The meshcat bridge (in a thread of this process) with the robot loaded.

    ``url`` is the page to open. :meth:`show` displays a configuration, :meth:`play` a run.
    """

    def __init__(self, robot: AerialManipulator, port: int, host: str = LOOPBACK) -> None:
        try:
            import meshcat
            from meshcat.servers.zmqserver import ZMQWebSocketBridge
            from pinocchio.visualize import MeshcatVisualizer
        except ImportError as exc:
            raise ViewerError(f"the viewer needs meshcat ({exc.name} is missing): "
                              f"uv sync --extra view") from None
        check_port(port, host)

        class Bridge(ZMQWebSocketBridge):
            """meshcat's bridge with its web server bound to ``host`` alone (meshcat's own
            listens on every interface); its ZeroMQ socket stays on 127.0.0.1."""

            def make_app(self):
                app = super().make_app()
                listen = app.listen
                app.listen = lambda p, **kw: listen(p, address=host, **kw)
                return app

        ready = threading.Event()
        box: dict[str, Any] = {}

        def serve() -> None:
            asyncio.set_event_loop(asyncio.new_event_loop())
            try:
                box["bridge"] = Bridge(host=LOOPBACK, port=port)
            except BaseException as exc:  # reported by the main thread
                box["error"] = exc
                ready.set()
                return
            ready.set()
            box["bridge"].run()

        self._thread = threading.Thread(target=serve, daemon=True, name="meshcat-bridge")
        self._thread.start()
        ready.wait(30.0)
        if "bridge" not in box:
            raise ViewerError(f"the meshcat server did not start on port {port}: "
                              f"{box.get('error', 'timed out')}")
        self.bridge = box["bridge"]
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.bridge.fileserver_port}/static/"
        self.robot = robot
        geom = primitive_geometry(robot)
        self.viz = MeshcatVisualizer(robot.model, geom, geom)
        self.viz.initViewer(viewer=meshcat.Visualizer(zmq_url=self.bridge.zmq_url))
        self.viz.loadViewerModel(rootNodeName=robot.name or "robot")
        # look at the x-z plane of the motion from -y, at the height of the arm: the camera
        # orbits the origin of /Cameras/default, its position given in three.js's y-up axes
        import meshcat.transformations as tf

        cam = self.viz.viewer["/Cameras/default"]
        cam.set_transform(tf.translation_matrix([0.0, 0.0, 0.5 * robot.reach]))
        cam["rotated/<object>"].set_property("position", [0.0, 0.3 * robot.reach,
                                                          3.0 * robot.reach])

    def show(self, q: np.ndarray) -> None:
        """Display the full configuration ``q`` (robot.nq,)."""
        self.viz.display(np.asarray(q, dtype=float))

    def play(self, t: np.ndarray, q: np.ndarray, *, fps: float = 30.0,
             stop: Callable[[], bool] = lambda: False) -> None:
        """Show the states ``q`` (n, nq) at their times ``t`` (n,) [s] once, at ``fps``."""
        frames = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
        began = time.perf_counter()
        for k, tk in enumerate(frames):
            if stop():
                return
            i = max(0, int(np.searchsorted(t, tk + 1e-9, side="right")) - 1)
            self.show(q[i])
            delay = began + (k + 1) / fps - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def close(self) -> None:
        """Stop the bridge's loop, then drop every ZeroMQ socket without lingering: a socket
        left open (or a message left unsent) makes ZeroMQ's context wait for ever when the
        process exits."""
        loop = getattr(self.bridge, "ioloop", None)
        if loop is not None:
            loop.add_callback(loop.stop)
            self._thread.join(5.0)
        contexts = {id(c): c for c in (getattr(self.viz.viewer.window, "context", None),
                                       getattr(self.bridge, "context", None)) if c is not None}
        for ctx in contexts.values():
            ctx.destroy(linger=0)
