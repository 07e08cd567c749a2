"""Terrain files to worlds: allowed files on disk (``files``), the bundled index (``index``), the sandboxed
parse (``sandbox``), the pipeline to a ground and its start poses (``pipeline``) and the backend's
terrain worker (``worker``)."""
