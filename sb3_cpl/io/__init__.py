"""Files: :mod:`~sb3_cpl.io.save_util` (model files written atomically, size limits), :mod:`~sb3_cpl.io.safe_load`
(loading a model file without unpickling it) and :mod:`~sb3_cpl.io.provenance` (digests of arrays and files, the code
revision, the CPU). Above :mod:`sb3_cpl.data` (its atomic writes), below :mod:`sb3_cpl.common`."""
