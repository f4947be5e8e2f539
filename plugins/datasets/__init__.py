"""Built-in datasets: the six synthetic twins (the real-data adapters register here too)."""

from uncle_bench.api import hookimpl

from .file_lists import REAL_DATASETS
from .synthetic import SYNTHETIC_TWINS


def _description(cls) -> str:
    first = (cls.__doc__ or "").strip().splitlines()[0]
    return first.rstrip(".")


@hookimpl
def uncle_bench_register_datasets(register):
    for cls in SYNTHETIC_TWINS:
        register(cls.name, cls, description=_description(cls))
    for cls in REAL_DATASETS:
        register(cls.name, cls, description=f"{cls.name} in the common UnCLe file-list format")
