"""Goral's add-on preferences: where bakes run (in Blender, on local worker processes, or
on a remote farm) and the form-factor cache; and Test Connection, which lists the farm's
workers."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from ..core.cache import DEFAULT_LIMIT
from ..core.errors import FarmError, GoralError
from .messages import in_panel_words

# The add-on's module name: "bl_ext.<repository>.goral" as an extension, "goral" when
# registered from the package directly (tests, scripts).
ADDON = sys.modules[__package__.rpartition(".")[0]].addon_name

FARMS = [
    ("HERE", "In Blender", "Run the bake's jobs inside Blender, in a thread beside the interface"),
    ("LOCAL", "Local Workers", "Run the heavy stages on worker processes on this computer, started for a "
                               "bake big enough to pay for their start (seconds: 8–10 s measured on 2 busy cores; "
                               "the command line's rule: 16 form-factor or gather jobs) and stopped after "
                               "it; smaller bakes run in Blender, and the bake's report says so"),
    ("REMOTE", "Remote Farm", "Send the jobs to a Dask scheduler started with `goral scheduler`, "
                              "whose workers run the same Goral"),
]


class GoralPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON

    farm: EnumProperty(name="Run Bakes", items=FARMS, default="HERE",
                       description="Where the heavy stages of a bake run")
    local_workers: IntProperty(name="Workers", default=0, min=0, soft_max=64,
                               description="How many worker processes, one thread each "
                                           "(0: one per core Blender may use)")
    worker_memory: FloatProperty(name="Memory per Worker", default=4.0, min=0.5, soft_max=64.0, precision=1,
                                 description="Gibibytes each worker may hold before Dask pauses it "
                                             "(Blender needs memory of its own too)")
    scheduler: StringProperty(name="Scheduler", default="",
                              description="Address of the farm's scheduler, such as tls://render-01:8786")
    tls_dir: StringProperty(name="Certificates", subtype="DIR_PATH", default="",
                            description="Folder of client certificates made by `goral farm-certs` "
                                        "(empty: plain TCP, for loopback only)")
    timeout: FloatProperty(name="Timeout", default=60.0, min=1.0, soft_max=600.0, subtype="TIME_ABSOLUTE",
                           unit="TIME_ABSOLUTE", description="Give up when the farm does not answer for this long")
    cache_folder: StringProperty(name="Cache Folder", subtype="DIR_PATH", default="",
                                 description="Where form factors are kept between bakes (empty: the per-user cache)")
    cache_limit: FloatProperty(name="Cache Size", default=DEFAULT_LIMIT / 2 ** 30, min=0.0, soft_max=64.0,
                               subtype="NONE", unit="NONE", precision=1,
                               description="Most gibibytes the cache may hold; the oldest files go first")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "farm", expand=True)
        if self.farm == "LOCAL":
            layout.prop(self, "local_workers")
            layout.prop(self, "worker_memory", text="Memory per Worker (GiB)")
            layout.operator("goral.test_farm", icon="LINKED")
        elif self.farm == "REMOTE":
            layout.prop(self, "scheduler")
            layout.prop(self, "tls_dir")
            layout.prop(self, "timeout")
            layout.operator("goral.test_farm", icon="LINKED")
        layout.prop(self, "cache_folder")
        layout.prop(self, "cache_limit", text="Cache Size (GiB)")
        row = layout.row()
        row.operator("goral.clear_cache", icon="TRASH", text=f"Clear Cache ({cache_text(context)})")


def get(context=None) -> GoralPreferences | None:
    """These preferences, or None where Goral runs without being an enabled add-on."""
    addons = (context or bpy.context).preferences.addons
    entry = addons.get(ADDON)
    return entry.preferences if entry is not None else None


def farm_options(context=None) -> dict:
    """BakeOptions fields for the farm these preferences name (in Blender: none).
    Refuses a remote scheduler while Blender's online access is off, saying why."""
    prefs = get(context)
    if prefs is None or prefs.farm == "HERE":
        return {"workers": 0, "scheduler": None, "tls_dir": None}
    if prefs.farm == "LOCAL":
        from ..core.bake import usable_cores

        check_bundled_farm()
        # A farm only for a stage with jobs enough to pay for its start, as the command line
        # does by default (farm/session.py OnDemandFarm, FARM_MIN_JOBS); the rest runs here.
        return {"workers": prefs.local_workers or usable_cores(), "scheduler": None, "tls_dir": None,
                "worker_memory": f"{prefs.worker_memory:g}GiB", "farm_always": False}
    from ..farm.addresses import PREFERENCES, check_scheduler, parse_scheduler

    address = prefs.scheduler.strip()
    if not address:
        raise GoralError("Remote Farm is chosen but no scheduler is set: enter its address in "
                         "Preferences → Add-ons → Goral, or choose In Blender")
    if not parse_scheduler(address, PREFERENCES).loopback and not bpy.app.online_access:
        raise GoralError(f"the farm at {address} is on the network, and Blender's online access is off: "
                         "allow it in Preferences → System → Network, or use a farm on this computer")
    check_bundled_farm()
    tls = Path(bpy.path.abspath(prefs.tls_dir)) if prefs.tls_dir else None
    address = str(check_scheduler(address, tls, PREFERENCES))       # the command line's checks, in UI words
    return {"workers": None, "scheduler": address, "tls_dir": tls, "timeout": prefs.timeout}


def check_bundled_farm() -> None:
    """Refuses the farm when another extension's Dask replaced the one Goral ships.

    Blender installs every extension's wheels into one folder, keeping the newest of each
    package: a second extension bundling a newer dask or distributed wins, and a farm
    whose workers run Goral's would then mix versions. A bake in Blender needs no Dask and
    is not affected."""
    import importlib.metadata

    package = Path(__file__).resolve().parents[1]
    for name in ("dask", "distributed"):
        shipped = sorted(package.glob(f"wheels/{name}-*.whl"))
        if not shipped:
            return                                   # not an installed extension (a development copy)
        wanted = shipped[0].name.split("-")[1]
        loaded = importlib.metadata.version(name)
        if loaded != wanted:
            raise GoralError(f"another extension installed {name} {loaded}, which replaced the {wanted} Goral "
                             "ships, and Goral's farm workers need theirs: run bakes In Blender, or remove "
                             "that extension")


def cache_options(context=None) -> dict:
    prefs = get(context)
    if prefs is None:
        return {"folder": None, "limit_bytes": DEFAULT_LIMIT}
    folder = Path(bpy.path.abspath(prefs.cache_folder)) if prefs.cache_folder else None
    return {"folder": folder, "limit_bytes": int(prefs.cache_limit * 2 ** 30)}


class GORAL_OT_test_farm(bpy.types.Operator):
    """Start or reach the farm and list its workers, their Goral and threads"""

    bl_idname = "goral.test_farm"
    bl_label = "Test Connection"

    def execute(self, context):
        from ..farm.runner import code_fingerprint

        try:
            options = farm_options(context)
            if options["workers"] == 0:
                self.report({"INFO"}, "bakes run in Blender: there is no farm to test")
                return {"FINISHED"}
            with _farm_client(options) as (client, where):
                workers = client.scheduler_info()["workers"]
                versions = client.run(code_fingerprint)
        except GoralError as error:
            self.report({"ERROR"}, in_panel_words(str(error)))
            return {"CANCELLED"}
        except OSError as error:
            self.report({"ERROR"}, in_panel_words(f"the scheduler answered, but asking its workers failed: {error}"))
            return {"CANCELLED"}
        mine = code_fingerprint()
        for address, info in sorted(workers.items()):
            theirs = tuple(versions.get(address, ("?", "?")))
            same = "same Goral" if theirs == mine else f"OTHER Goral {theirs[0]} ({theirs[1]})"
            self.report({"INFO"}, f"{info.get('name', address)}: {info.get('nthreads', '?')} threads, {same}")
        self.report({"INFO"}, f"{len(workers)} workers {where}")
        return {"FINISHED"}


@contextlib.contextmanager
def _farm_client(options: dict):
    """A client of the farm these options name, and where it is: the remote scheduler, or
    a local farm started for the test (and stopped after it) with all its workers joined."""
    from ..farm.local import LocalFarm
    from ..farm.session import _connect

    if options["scheduler"] is not None:
        client = _connect(options["scheduler"], options["tls_dir"], timeout=min(options["timeout"], 10.0))
        try:
            yield client, f"at {options['scheduler']}"
        finally:
            client.close()
        return
    with LocalFarm(options["workers"], memory_limit=options["worker_memory"]) as local:
        client = _connect(local.address, local.tls_dir, timeout=30.0)
        try:
            try:
                client.wait_for_workers(local.workers, timeout=60.0)
            except TimeoutError:
                raise FarmError(f"not all {local.workers} local workers started within 60 s: "
                                "ask for fewer, or run bakes In Blender") from None
            yield client, "on this computer, started for the test and stopped"
        finally:
            client.close()


def cache_text(context=None) -> str:
    """The form-factor cache's size and folder, as the preferences show it."""
    from ..core.cache import FormFactorCache

    try:
        info = FormFactorCache(**cache_options(context)).info()
    except (GoralError, OSError):
        return "unreadable"
    size = info["bytes"]
    shown = f"{size / 2 ** 30:.1f} GiB" if size >= 2 ** 30 else f"{size / 2 ** 20:.0f} MiB"
    return f"{shown} in {info['entries']} files"


class GORAL_OT_clear_cache(bpy.types.Operator):
    """Delete every form-factor file in the cache folder (bakes compute them again); the folder
    stays where it is, for the next bake"""

    bl_idname = "goral.clear_cache"
    bl_label = "Clear Cache"

    def execute(self, context):
        from ..core.cache import FormFactorCache

        try:
            cache = FormFactorCache(**cache_options(context))
            freed = cache.info()["bytes"]
            removed = cache.clear()
        except (GoralError, OSError) as error:
            self.report({"ERROR"}, in_panel_words(f"cannot clear the form-factor cache: {error}"))
            return {"CANCELLED"}
        self.report({"INFO"}, f"removed {removed} form-factor files ({freed / 2 ** 20:.0f} MiB) from {cache.folder}")
        return {"FINISHED"}


classes = (GoralPreferences, GORAL_OT_test_farm, GORAL_OT_clear_cache)
register, unregister = bpy.utils.register_classes_factory(classes)
