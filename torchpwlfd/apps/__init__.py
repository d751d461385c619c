"""Applications built on the library: :mod:`torchpwlfd.apps.demo` (``torchpwlfd demo``, the main job
end to end). Only the command line (:mod:`torchpwlfd.cli`) imports them; the library never does."""
