"""Built-in continual-learning strategies."""

from uncle_bench.plugins import hookimpl

from .finetune import Finetune

STRATEGIES = [
    (Finetune, "Finetuned: the unsupervised loss alone on each new dataset (lower bound)"),
]


@hookimpl
def uncle_bench_register_strategies(register):
    for cls, description in STRATEGIES:
        register(cls.name, cls, description)
