"""Applications built on the library: :mod:`torchpwlfd.apps.online` (the real-time adaptation loop,
re-exported as :mod:`torchpwlfd.online`) and :mod:`torchpwlfd.apps.demo` (``torchpwlfd demo``, the main
job end to end; only the command line, :mod:`torchpwlfd.cli`, imports it)."""
