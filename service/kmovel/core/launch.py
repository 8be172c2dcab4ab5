"""How the pipeline's stages reach the device: recorded launches, graphs, staging copies.

:class:`Launcher` is shared by every stage of a :class:`~kmovel.core.pipeline.ForcePipeline`.
It owns

- the launch cache: ``wp.launch(..., record_cmd=True)`` packs a kernel's arguments once,
  later calls only set the dimension (packing costs ~15 µs a launch on the CPU);
- the graph cache: the device half of a call is run eagerly the first time its launch
  sequence (a key) is seen, captured the second time and replayed from then on (one graph
  launch, one synchronisation per call on CUDA); at most ``max_graphs`` are kept;
- the host twins of device arrays (pinned on CUDA, so copies are asynchronous and can live
  in a graph; on the CPU the array itself) and the copies between them.

With ``fixed`` launch dimensions (CUDA, and the CPU graph layout) a list kernel is launched
at the list's capacity and returns early past the count the device holds; otherwise at the
exact count, read from the counter array (free on the CPU: it is host memory).
"""

from __future__ import annotations

import ctypes
import warnings
from collections import OrderedDict

#: Graphs kept per pipeline (one per distinct launch sequence; more means a moving sensor).
MAX_GRAPHS = 8
#: Recorded launches kept: a few dozen per launch sequence; more means argument churn
#: (a sensor whose pose changes every frame), and the oldest are dropped.
MAX_COMMANDS = 512


def _same_args(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if x is y:
            continue
        if hasattr(x, "ptr") or hasattr(y, "ptr") or type(x) is not type(y) or not bool(x == y):
            return False
    return True


def _direct_cpu_call(cmd):
    """``(forward, bounds, bounds_ref, args_ref, args)`` to run a recorded 1-D CPU launch by
    calling its compiled entry point directly, or None where that does not apply.

    ``Launch.launch`` on the CPU re-packs every argument into a fresh ctypes struct and
    rebuilds the bounds on each ``set_dim``, ~15 µs a launch; the argument struct does not
    change between launches of one recorded command, only the dimension does. Warp
    internals: anything unexpected (other Warp versions) falls back to ``Launch.launch``.
    """
    try:
        if cmd.block_dim != 1 or cmd.adjoint or len(cmd.kernel.adj.args) != len(cmd.params) - 1:
            return None
        fields = [
            (a.label, type(v)) for a, v in zip(cmd.kernel.adj.args, cmd.params[1:], strict=True)
        ]
        args = type("DirectArgs", (ctypes.Structure,), {"_fields_": fields})()
        for (name, _), v in zip(fields, cmd.params[1:], strict=True):
            setattr(args, name, v)
        bounds = type(cmd.params[0])(1)
        if len(bounds.shape) != 1:
            return None
        return (cmd.hooks.forward, bounds, ctypes.byref(bounds), ctypes.byref(args), args)
    except Exception:
        return None


class RecordedLaunch:
    """A recorded ``wp.launch`` (``record_cmd=True``, first dimension ``dim``) run at any 1-D
    dimension, for host-side passes outside a :class:`Launcher` (the self-collision pass):
    on the CPU its compiled entry point is called directly (:func:`_direct_cpu_call`)."""

    def __init__(self, cmd, dim: int):
        self.cmd, self.dim = cmd, int(dim)
        self.direct = _direct_cpu_call(cmd) if cmd.device.is_cpu else None

    def run(self, dim: int) -> None:
        if dim <= 0:
            return
        if self.direct is not None:
            forward, bounds, bounds_ref, args_ref, _ = self.direct
            bounds.shape[0] = dim
            bounds.size = dim
            forward(bounds_ref, args_ref)
            return
        if dim != self.dim:  # set_dim rebuilds the bounds: only when they change
            self.cmd.set_dim(dim)
            self.dim = dim
        self.cmd.launch()


class Launcher:
    """Launch cache, graph cache and host staging of one Warp device.

    Parameters
    ----------
    wp : the warp module (initialised)
    device : a ``wp.Device``
    use_graphs : replay the device half of each call as a captured graph
    max_graphs, max_commands : bounds of the graph and launch caches
    """

    def __init__(
        self,
        wp,
        device,
        use_graphs: bool,
        max_graphs: int = MAX_GRAPHS,
        max_commands: int = MAX_COMMANDS,
    ):
        self.wp = wp
        self.device = device
        self.is_cuda = bool(device.is_cuda)
        self.use_graphs = bool(use_graphs)
        #: fixed launch dimensions (list capacities, kernels exit past the device count):
        #: what a graph needs, since it cannot read a count on the host between kernels
        self.fixed = self.is_cuda or self.use_graphs
        self.max_graphs = int(max_graphs)
        self.max_commands = int(max_commands)
        self._cmds: OrderedDict = OrderedDict()
        self._graphs: OrderedDict = OrderedDict()
        self._seen: dict = {}
        self.counts = None
        self._counts_np = None

    # --- arrays ------------------------------------------------------------------------------

    def zeros(self, n, dtype):
        return self.wp.zeros(n, dtype=dtype, device=self.device)

    def array(self, data, dtype):
        return self.wp.array(data, dtype=dtype, device=self.device)

    def twin(self, arr):
        """Host buffer a device array is staged through: pinned on CUDA; on the CPU the array
        itself."""
        if not self.is_cuda:
            return arr
        return self.wp.zeros(arr.shape, dtype=arr.dtype, device="cpu", pinned=True)

    def h2d(self, dev, host, count: int = 0) -> None:
        if dev is not host and (count > 0 or dev.size):
            self.wp.copy(dev, host, count=count)

    def d2h(self, host, dev) -> None:
        if host is not dev:
            self.wp.copy(host, dev)

    def sync(self) -> None:
        """The one wait of a call (CUDA: the copies back land in pinned host buffers)."""
        if self.is_cuda:
            self.wp.synchronize_stream(self.device.stream)

    def set_counts(self, counts) -> None:
        """The device counter array whose entries size the list launches."""
        self.counts = counts
        self._counts_np = counts.numpy() if not self.is_cuda else None

    def count(self, idx: int, cap: int) -> int:
        """Launch dimension for a device-length list: exact on the CPU, the capacity with
        fixed dimensions."""
        if self.fixed:
            return cap
        return min(int(self._counts_np[idx]), cap)

    # --- launches ----------------------------------------------------------------------------

    def launch(self, kernel, dim, inputs) -> None:
        """Launch through a recorded command (re-recorded when an argument changed).

        Eager CPU launches call the kernel's entry point directly (:func:`_direct_cpu_call`);
        graph layouts go through ``Launch.launch``, which a capture records.
        """
        if dim <= 0:
            return
        key = (kernel.key, id(inputs[0]), len(inputs))
        hit = self._cmds.get(key)
        if hit is None or not _same_args(hit[0], inputs):
            cmd = self.wp.launch(
                kernel, dim=dim, inputs=inputs, device=self.device, record_cmd=True
            )
            direct = None if self.fixed else _direct_cpu_call(cmd)
            hit = [list(inputs), cmd, direct, dim]
            self._cmds[key] = hit
            if len(self._cmds) > self.max_commands:
                self._cmds.popitem(last=False)
        direct = hit[2]
        if direct is not None:
            forward, bounds, bounds_ref, args_ref, _ = direct
            bounds.shape[0] = dim
            bounds.size = dim
            forward(bounds_ref, args_ref)
            return
        if hit[3] != dim:  # set_dim rebuilds the bounds: only when they change
            hit[1].set_dim(dim)
            hit[3] = dim
        hit[1].launch()

    @property
    def n_commands(self) -> int:
        return len(self._cmds)

    def forget_commands(self) -> None:
        self._cmds.clear()

    # --- graphs ------------------------------------------------------------------------------

    @property
    def graph_keys(self) -> list:
        return list(self._graphs)

    def drop_graphs(self) -> None:
        """Forget captured graphs: call whenever a buffer a graph may reference is replaced."""
        self._graphs.clear()
        self._seen.clear()

    def run(self, key, ops) -> None:
        """Run the device half ``ops`` eagerly, or as a graph replay once ``key`` repeats.

        ``key[0]`` names the call (ingest, compute, cycle); a different key under the same
        name is a new launch sequence, run eagerly once before it is captured.
        """
        if not self.use_graphs or key is None:
            ops()
            return
        wp = self.wp
        graph = self._graphs.get(key)
        if graph is None:
            if self._seen.get(key[0]) != key:  # first sighting: eager (also loads modules)
                self._seen[key[0]] = key
                ops()
                return
            try:
                with wp.ScopedCapture(device=self.device, force_module_load=False) as cap:
                    ops()
                graph = cap.graph
            except Exception as e:  # an unsupported operation: stay correct, go eager
                warnings.warn(f"graph capture failed, launching eagerly: {e}", stacklevel=3)
                self.use_graphs = False
                ops()
                return
            if len(self._graphs) >= self.max_graphs:
                self._graphs.popitem(last=False)
            self._graphs[key] = graph
        wp.capture_launch(graph)
