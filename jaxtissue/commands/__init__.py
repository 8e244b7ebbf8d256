"""Sub-commands of the ``jaxtissue`` command line, one module each (see ``jaxtissue.cli``)."""
