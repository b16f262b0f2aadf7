"""The executor of the workflow layer: one chunked map over items, its backends, its store,
its JSON encoder and its progress reporters (sweep, tune and the worst-case search use it)."""

from ._backend import (
    AbstractBackend as AbstractBackend,
    AbstractEvaluation as AbstractEvaluation,
    Devices as Devices,
    Runner as Runner,
    Workers as Workers,
    check_devices as check_devices,
    make_backend as make_backend,
)
from ._cache import (
    cache_directory as cache_directory,
    enable_compilation_cache as enable_compilation_cache,
)
from ._encode import (
    decode_float as decode_float,
    dumps as dumps,
    from_json as from_json,
    to_json as to_json,
)
from ._map import Execution as Execution, chunk_bounds as chunk_bounds, execute as execute
from ._progress import (
    AbstractProgress as AbstractProgress,
    CallbackProgress as CallbackProgress,
    NoProgress as NoProgress,
    TextProgress as TextProgress,
    as_progress as as_progress,
)
from ._store import (
    ChunkStore as ChunkStore,
    atomic_write as atomic_write,
    fingerprint as fingerprint,
    read_arrays as read_arrays,
    read_json as read_json,
    system_fingerprint as system_fingerprint,
    write_arrays as write_arrays,
    write_json as write_json,
    write_text as write_text,
)
from ._workers import (
    CpuWorkers as CpuWorkers,
    Stored as Stored,
    available_cpus as available_cpus,
    check_workers as check_workers,
    split as split,
)
