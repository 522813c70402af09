"""Workers started by a cluster manager Dask already supports, not by Goral: dask-jobqueue
submits batch jobs whose command is `goral worker` (docs/farm.md). Its local job runner
runs the same job scripts a SLURM, PBS or SGE cluster would, as child processes."""

from __future__ import annotations

import sys

import dask
import numpy as np

from goral.core.bake import BakeSettings, bake, run_here
from goral.core.formfactors import FormFactorSettings
from goral.core.samples import cornell_box
from goral.farm.certs import write_farm_certificates
from goral.farm.runner import DaskRunner
from goral.farm.security import head_node_security, security_for
from goral.farm.services import SCHEDULER_CONFIG, WORKER_TTL

SETTINGS = BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(block_rows=16))


def test_dask_jobqueue_jobs_that_run_goral_worker_serve_a_bake_with_the_bits_of_one_here(tmp_path):
    from dask_jobqueue.local import LocalCluster
    from distributed import Client

    certs = tmp_path / "certs"
    write_farm_certificates(certs, hosts=["127.0.0.1"])
    here = bake(cornell_box(), SETTINGS, run=run_here)

    # What docs/farm.md's head-node script does, with LocalCluster for SLURMCluster.
    with dask.config.set(SCHEDULER_CONFIG), \
            LocalCluster(cores=1, processes=1, memory="2GiB", python=sys.executable, worker_command="goral worker",
                         security=head_node_security(certs), n_workers=2,
                         scheduler_options={"host": "127.0.0.1", "port": 0, "dashboard_address": "127.0.0.1:0"},
                         ) as cluster:
        script = cluster.job_script()
        with Client(cluster.scheduler_address, security=security_for("client", certs)) as client:
            client.wait_for_workers(2, timeout=120)
            names = sorted(w["name"] for w in client.scheduler_info()["workers"].values())
            ttl = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.worker_ttl)
            on_farm = bake(cornell_box(), SETTINGS, run=DaskRunner(client))
            served = sum(client.run(lambda dask_worker: dask_worker.state.executed_count).values())

    assert f"{sys.executable} -m goral worker tls://127.0.0.1:" in script
    assert "--tls-cert" in script and str(certs / "worker.pem") in script
    assert names == ["LocalCluster-0", "LocalCluster-1"], names      # the jobs jobqueue submitted
    assert ttl == float(WORKER_TTL.rstrip("s"))                     # Goral's scheduler settings took
    assert served > 0
    for mine, theirs in ((here.irradiance, on_farm.irradiance), (here.corner_radiance, on_farm.corner_radiance)):
        np.testing.assert_array_equal(theirs, mine)
