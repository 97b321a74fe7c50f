"""Data-parallel SGD on one machine: worker processes that each run a share of a minibatch.

On a laptop's few cores one process does not keep two cores busy during an SGD update:
most of the network's operators are memory-bound passes over place-sized tensors, Python
and the autograd engine run on one thread, and the second thread of each operator only
helps the largest ones. Measured here (2 cores, minibatch 128, ``hetero``): an update takes
33 ms with 2 threads and 41 ms with 1, while *two* single-threaded processes each doing
half the minibatch take 24-26 ms side by side. :class:`GradientWorkers` is that split,
hidden inside ``evaluate_actions`` so that SB3's ``PPO.train`` (and A2C's) runs unchanged:

* the minibatch is cut into contiguous parts; the first is evaluated here, the others
  by forked worker processes (each with one thread) that hold a copy of the policy whose
  parameters live in shared memory, so every optimizer step is seen by all of them;
* the workers' outputs (values, log-probabilities, entropies) join the local ones through
  two autograd functions: :class:`_SendOutputGradients`, created last, so the backward pass
  reaches it first and ships the gradients of the workers' outputs to them, and
  :class:`_CollectParameterGradients`, created first, so it runs last, after the local
  backward has overlapped with the workers', and adds their parameter gradients;
* observations travel through shared buffers allocated once (grown when a part is
  larger), so a minibatch costs two small messages per worker each way.

The gradient is the sum of the parts' gradients: the same function as one process
computes, in another floating-point summation order (differences near 1e-7 relative).
The split is deterministic, so the same seed gives the same run.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import torch as th

#: A part smaller than this is not worth a round trip: smaller minibatches run locally.
MIN_PART = 16


def _flat_size(parameters: list[th.Tensor]) -> int:
    return sum(p.numel() for p in parameters)


def _serve(policy: Any, connection: Connection, buffers: dict, gradients: th.Tensor) -> None:
    """A worker's loop: evaluate a part of a minibatch, then backpropagate through it."""
    th.set_num_threads(1)
    policy._is_gradient_worker = True  # never split again inside the worker
    parameters = [p for p in policy.parameters() if p.requires_grad]
    outputs: tuple[th.Tensor, ...] = ()
    while True:
        try:
            message = connection.recv()
        except EOFError:
            return
        kind = message[0]
        if kind == "buffers":
            buffers = message[1]
        elif kind == "forward":
            _, size = message
            observations = {key: value[:size] for key, value in buffers["observations"].items()}
            actions = buffers["actions"][:size]
            policy.set_training_mode(True)
            with th.enable_grad():
                values, log_prob, entropy = policy.evaluate_actions(observations, actions)
            outputs = (values, log_prob, entropy)
            connection.send(tuple(t.detach().numpy() for t in outputs))
        elif kind == "backward":
            output_gradients = [th.as_tensor(g) for g in message[1]]
            used = [(t, g) for t, g in zip(outputs, output_gradients, strict=True) if t.requires_grad]
            grads = th.autograd.grad(
                [t for t, _ in used], parameters, [g for _, g in used], allow_unused=True
            )
            offset = 0
            for parameter, grad in zip(parameters, grads, strict=True):
                view = gradients[offset : offset + parameter.numel()]
                if grad is None:
                    view.zero_()
                else:
                    view.copy_(grad.reshape(-1))
                offset += parameter.numel()
            outputs = ()
            connection.send("done")
        elif kind == "close":
            return


class GradientWorkers:
    """Worker processes that evaluate and backpropagate parts of a training minibatch.

    Parameters
    ----------
    policy : SATGraphPolicy
        The policy; its parameters are moved to shared memory (in place: the optimizer
        keeps them) and each worker forks with a copy of it.
    num_workers : int
        Number of worker processes; the minibatch is cut into ``num_workers + 1`` parts.

    Notes
    -----
    Workers use the ``fork`` start method (Linux and macOS with ``fork`` available): they
    inherit the imported modules and the policy, so starting one takes milliseconds. While
    they live, this process runs its own operators on
    ``max(1, threads - num_workers)`` threads, so the cores are not oversubscribed.
    """

    def __init__(self, policy: Any, num_workers: int) -> None:
        if "fork" not in mp.get_all_start_methods():
            raise ValueError(
                "sgd_workers > 0 needs the 'fork' start method, which this platform lacks; "
                "use sgd_workers=0"
            )
        self.num_workers = num_workers
        self.parameters = [p for p in policy.parameters() if p.requires_grad]
        policy.share_memory()
        self._pointers = [p.data_ptr() for p in self.parameters]
        self.gradients = [
            th.zeros(_flat_size(self.parameters)).share_memory_() for _ in range(num_workers)
        ]
        self.buffers: list[dict] = [{} for _ in range(num_workers)]
        self.capacity = 0
        context = mp.get_context("fork")
        self.connections: list[Connection] = []
        self.processes = []
        for index in range(num_workers):
            ours, theirs = context.Pipe()
            process = context.Process(
                target=_serve,
                args=(policy, theirs, {}, self.gradients[index]),
                daemon=True,
                name=f"satgraph-sgd-worker-{index}",
            )
            process.start()
            theirs.close()
            self.connections.append(ours)
            self.processes.append(process)
        self.threads = th.get_num_threads()
        th.set_num_threads(max(1, self.threads - num_workers))

    def matches(self, policy: Any) -> bool:
        """Whether the workers still share ``policy``'s parameter storage."""
        parameters = [p for p in policy.parameters() if p.requires_grad]
        return [p.data_ptr() for p in parameters] == self._pointers and all(
            process.is_alive() for process in self.processes
        )

    def _receive(self, index: int) -> Any:
        try:
            return self.connections[index].recv()
        except EOFError:
            self.close()
            raise RuntimeError(
                f"SGD worker {index} died (exit code {self.processes[index].exitcode}); "
                "set sgd_workers=0 to train in one process"
            ) from None

    def _grow(self, observations: dict[str, th.Tensor], size: int) -> None:
        capacity = max(size, 2 * self.capacity)
        for index, connection in enumerate(self.connections):
            buffers = {
                "observations": {
                    key: th.empty((capacity, *value.shape[1:]), dtype=value.dtype).share_memory_()
                    for key, value in observations.items()
                },
                "actions": th.empty(capacity, dtype=th.long).share_memory_(),
            }
            self.buffers[index] = buffers
            connection.send(("buffers", buffers))
        self.capacity = capacity

    def forward(self, parts: list[tuple[dict[str, th.Tensor], th.Tensor]]) -> None:
        """Start evaluating one part per worker (returns at once)."""
        largest = max(len(actions) for _, actions in parts)
        if largest > self.capacity or set(parts[0][0]) != set(
            self.buffers[0].get("observations", {})
        ):
            self._grow(parts[0][0], largest)
        for index, (observations, actions) in enumerate(parts):
            buffers = self.buffers[index]
            size = len(actions)
            for key, value in observations.items():
                buffers["observations"][key][:size].copy_(value)
            buffers["actions"][:size].copy_(actions.long().reshape(-1))
            self.connections[index].send(("forward", size))

    def receive_outputs(self) -> list[tuple[th.Tensor, th.Tensor, th.Tensor]]:
        """The workers' values, log-probabilities and entropies, in part order."""
        return [tuple(th.as_tensor(a) for a in self._receive(i)) for i in range(self.num_workers)]

    def send_output_gradients(self, gradients: list[list[np.ndarray]]) -> None:
        for connection, grads in zip(self.connections, gradients, strict=True):
            connection.send(("backward", grads))

    def collect_parameter_gradients(self) -> list[th.Tensor]:
        """Sum of the workers' parameter gradients, one tensor per parameter."""
        for index in range(self.num_workers):
            if self._receive(index) != "done":
                raise RuntimeError("SGD worker answered out of turn")
        total = self.gradients[0].clone()
        for flat in self.gradients[1:]:
            total += flat
        return [
            chunk.view_as(p)
            for chunk, p in zip(total.split([p.numel() for p in self.parameters]), self.parameters)
        ]

    def close(self) -> None:
        """Stop the workers and give this process its threads back."""
        for connection in self.connections:
            try:
                connection.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            connection.close()
        for process in self.processes:
            process.join(timeout=5)
            if process.is_alive():
                process.terminate()
        self.connections, self.processes = [], []
        th.set_num_threads(self.threads)


class _CollectParameterGradients(th.autograd.Function):
    """Created before the local forward, so the backward pass reaches it last: it waits for
    the workers and returns their parameter gradients (added to the local ones)."""

    @staticmethod
    def forward(ctx, workers: GradientWorkers, *parameters: th.Tensor) -> th.Tensor:
        ctx.workers = workers
        return parameters[0].new_zeros(())

    @staticmethod
    def backward(ctx, _grad: th.Tensor):
        return (None, *ctx.workers.collect_parameter_gradients())


class _SendOutputGradients(th.autograd.Function):
    """Created after the local forward, so the backward pass reaches it first: it sends
    the gradients of the workers' outputs to them, who backpropagate while we do."""

    @staticmethod
    def forward(ctx, workers: GradientWorkers, token: th.Tensor, *outputs: th.Tensor):
        ctx.workers = workers
        ctx.shapes = [o.shape for o in outputs]
        return tuple(o.clone() for o in outputs)

    @staticmethod
    def backward(ctx, *grads: th.Tensor):
        grads = [
            np.zeros(shape, dtype=np.float32) if g is None else g.detach().numpy()
            for g, shape in zip(grads, ctx.shapes, strict=True)
        ]
        per_worker = [grads[i : i + 3] for i in range(0, len(grads), 3)]
        ctx.workers.send_output_gradients(per_worker)
        return (None, th.zeros(()), *[None] * len(grads))


def split_evaluate_actions(
    workers: GradientWorkers,
    evaluate_local,
    observations: dict[str, th.Tensor],
    actions: th.Tensor,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """``evaluate_actions`` over a minibatch, its parts spread over this process and the
    workers; the outputs are those of the whole minibatch, in order."""
    size = len(actions)
    bounds = np.linspace(0, size, workers.num_workers + 2).round().astype(int)
    token = _CollectParameterGradients.apply(workers, *workers.parameters)
    parts = [
        ({key: value[lo:hi] for key, value in observations.items()}, actions[lo:hi])
        for lo, hi in zip(bounds[1:-1], bounds[2:], strict=True)
    ]
    workers.forward(parts)
    local = evaluate_local({key: value[: bounds[1]] for key, value in observations.items()},
                           actions[: bounds[1]])
    remote = [t for triple in workers.receive_outputs() for t in triple]
    remote = _SendOutputGradients.apply(workers, token, *remote)
    values = th.cat([local[0], *remote[0::3]])
    log_prob = th.cat([local[1], *remote[1::3]])
    entropy = th.cat([local[2], *remote[2::3]])
    return values, log_prob, entropy


def default_workers() -> int:
    """One worker when this machine has at least two cores, else none."""
    return 1 if (os.cpu_count() or 1) >= 2 else 0
