"""Built-in datasets: the six synthetic twins and the six real datasets (read as their publishers
ship them, or from the UnCLe file lists: ``publisher/``)."""

from uncle_bench.api import hookimpl

from .publisher import PUBLISHER_DATASETS
from .synthetic import SYNTHETIC_TWINS


def _description(cls) -> str:
    first = (cls.__doc__ or "").strip().splitlines()[0]
    return first.rstrip(".")


@hookimpl
def uncle_bench_register_datasets(register):
    for cls in SYNTHETIC_TWINS:
        register(cls.name, cls, description=_description(cls))
    for cls in PUBLISHER_DATASETS:
        register(cls.name, cls, description=f"{_description(cls)} (or the UnCLe file lists)")
