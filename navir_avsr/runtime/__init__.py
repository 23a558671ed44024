"""The ground floor for jobs: what corpus builds, training, evaluations and sweeps all run on.

Modules, one job each; none imports anything of navir but :mod:`navir_avsr.errors`:
    backends  LocalBackend / RayBackend: jobs in worker processes or on a Ray cluster, make_backend
    workers   worker pools, SIGTERM as an exception (Terminated), heap trimming
    atomic    atomic file writes, whole-line JSONL appends, stale temporaries, WriteError
    versions  the package version and versions(): what a results file records
    cache     default_cache_dir(): where rebuildable data lives
"""
