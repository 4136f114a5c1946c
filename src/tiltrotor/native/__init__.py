"""Everything that crosses into C: the build and object cache (:mod:`.build`), the C sources of
the cascade library and the closed loop (``csrc/``, :mod:`.sources`), the cascade library called
through ctypes (:mod:`.library`), the compiled closed loop (:mod:`.loop`) and the C99 export
(:mod:`.export`).

Layering: ``model`` <- ``control`` <- ``native`` <- ``sim``. :mod:`.build` is the one leaf
(``casadi`` and the verified cache only): the model and the controllers compile their CasADi
functions through it and import nothing else from here.
"""
