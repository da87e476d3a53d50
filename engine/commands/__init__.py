"""Sub-commands of the ``wlplan`` CLI, one module each (see ``engine.cli``)."""
