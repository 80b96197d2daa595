"""Batch jobs (ops): ``POST /v1/jobs`` submits, a runner (service/jobs/runner.py: the server's thread or
``priordrive jobs run``) executes on Ray. A job kind is one module here (``reencode.py``, ``consolidate.py``:
its ``KIND``, ``plan`` listing its items, and the work of an item in its own unit of work), registered in
``runner.PLANS`` and run by ``Runner.run_job``."""
