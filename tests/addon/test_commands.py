"""`blender -b --command goral …`: the handler the extension registers is Goral's command line."""

from goral.addon import commands


def test_the_command_is_the_cli_and_takes_the_form_dask_jobqueue_writes(capsys):
    assert commands.execute(["version"]) == 0
    plain = capsys.readouterr().out
    # dask-jobqueue's job line "PYTHON -m WORKER_COMMAND …", with PYTHON "blender -b
    # --command goral" and WORKER_COMMAND "goral version", hands the handler this:
    assert commands.execute(["-m", "goral", "version"]) == 0
    assert capsys.readouterr().out == plain and plain.startswith("goral ")


def test_a_bad_worker_command_is_a_usage_error_naming_the_fix(capsys):
    assert commands.execute(["-m", "goral", "worker"]) == 2
    assert "pass --scheduler" in capsys.readouterr().err
    assert commands.execute(["worker", "tls://10.0.0.1:8786", "--tls-cert", "worker.pem"]) == 2
    assert "all three of --tls-ca-file, --tls-cert and --tls-key" in capsys.readouterr().err
