"""Which workers get Goral's jobs: the ones that run the same code as the client.

A worker plugin checks each worker where it runs, now and whenever one joins later, and
only a worker whose Goral sources, numpy, embreex and BLAS match the client's is offered
the Dask resource every Goral job asks for; any other never gets a job.
"""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

from .runner import code_fingerprint


def resource_name(fingerprint: tuple[str, str]) -> str:
    """The resource a worker of this code offers, and Goral's jobs ask for."""
    return f"goral-{fingerprint[0]}-{fingerprint[1]}"


class SameGoral(WorkerPlugin):
    """Offers ``resource_name(fingerprint)``, one per thread, on workers that match it."""

    idempotent = True                   # registered by every bake; runs once per worker

    def __init__(self, fingerprint: tuple[str, str]):
        self.fingerprint = tuple(fingerprint)
        self.name = f"goral-gate-{fingerprint[1]}"

    async def setup(self, worker) -> None:
        if tuple(code_fingerprint()) == self.fingerprint:
            await worker.set_resources(**{resource_name(self.fingerprint): worker.state.nthreads})
