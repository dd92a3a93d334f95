"""Where the computation runs: devices and meshes (:mod:`~wmrjax.runtime.sharding`), several
processes (:mod:`~wmrjax.runtime.distributed`), JAX's persistent compilation cache
(:mod:`~wmrjax.runtime.cache`) and XLA-CPU's code generation flags
(:mod:`~wmrjax.runtime.cpu_codegen`). No command-line code here."""
