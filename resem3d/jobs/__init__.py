"""The job machinery both HTTP job services share (reconstruction, trainer).

- `store`: jobs and progress events in SQL (SQLite by default, PostgreSQL to share a queue across
  hosts), atomic claims, leases and recovery after a crash.
- `worker`: a thread that claims jobs and runs each in its own process (`JobContext` for progress
  and cancellation).
- `api`: the FastAPI routes (``/v1/jobs``, artifacts, ``/healthz``) and the upload limit.
- `service`: `JobService`, a `resem3d.runtime.Service` with the API under uvicorn, a worker and
  progress on Zenoh (``resem3d/jobs/<service>/<id>``).
- `client`: what the CLIs use to submit, follow and download.
"""
