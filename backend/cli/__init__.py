"""The ``hexapod`` command line: scenarios and tools (``main``), the service commands (``service``)."""
