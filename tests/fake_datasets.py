"""A tiny in-test dataset plugin (two flat-ish scenes), independent of the synthetic twins."""

import torch

from uncle_bench import hookimpl
from uncle_bench.interfaces import DatasetAdapter, EvalProtocol, EvalSample, TrainSample

H, W = 24, 32
K = torch.tensor([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])


class _Fake(DatasetAdapter):
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0)
    depth = 2.0

    def _img(self, i):
        return torch.rand(3, H, W, generator=torch.Generator().manual_seed(i))

    def _sparse(self, i):
        mask = torch.rand(1, H, W, generator=torch.Generator().manual_seed(1000 + i)) < 0.05
        return mask.float() * self.depth

    def num_train(self):
        return int(self.options.get("num_train", 8))

    def num_eval(self):
        return 3

    def train_sample(self, i):
        step = torch.eye(4)
        step[0, 3] = 0.1
        back = torch.eye(4)
        back[0, 3] = -0.1
        return TrainSample(self._img(i), self._img(i + 1), self._img(i + 2), self._sparse(i), K.clone(),
                           f"train/{i}", self.name, pose_prev=step, pose_next=back)

    def eval_sample(self, i):
        gt = torch.full((1, H, W), self.depth) + 0.1 * self._img(50 + i)[:1]
        return EvalSample(self._img(50 + i), self._sparse(50 + i), K.clone(), gt, f"eval/{i}", self.name)


class FakeA(_Fake):
    name = "fake-a"


class FakeB(_Fake):
    name = "fake-b"
    depth = 3.0


class FakeC(_Fake):
    name = "fake-c"
    depth = 1.0


@hookimpl
def uncle_bench_register_datasets(register):
    for cls in (FakeA, FakeB, FakeC):
        register(cls.name, cls)


@hookimpl
def uncle_bench_register_sequences(register):
    register("fake-abc", ["fake-a", "fake-b", "fake-c"])
