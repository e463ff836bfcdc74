"""A tiny registered model, dataset and metric for exercising the training tools (train, test,
resume, distributed) in seconds. Not part of the plugin."""
import torch
from mmdet3d.registry import DATASETS, METRICS, MODELS
from mmengine.evaluator import BaseMetric
from mmengine.model import BaseModel
from torch.utils.data import Dataset


@DATASETS.register_module()
class ToyLinearDataset(Dataset):
    """y = x @ w + 1 with a fixed w; deterministic from the index."""

    def __init__(self, num_samples: int = 16, in_features: int = 4) -> None:
        generator = torch.Generator().manual_seed(0)
        self.inputs = torch.randn(num_samples, in_features, generator=generator)
        self.weight = torch.arange(1, in_features + 1, dtype=torch.float32)
        self.metainfo = dict(classes=('value', ))

    def __len__(self) -> int:
        return len(self.inputs)

    def __getitem__(self, index: int) -> dict:
        x = self.inputs[index]
        return dict(inputs=x, data_samples=(x @ self.weight + 1.0).reshape(1))


@MODELS.register_module()
class ToyLinearModel(BaseModel):

    def __init__(self, in_features: int = 4) -> None:
        super().__init__()
        self.linear = torch.nn.Linear(in_features, 1)

    def forward(self, inputs, data_samples=None, mode='tensor'):
        inputs = torch.stack(inputs) if isinstance(inputs, list) else inputs
        pred = self.linear(inputs)
        if mode == 'loss':
            target = torch.stack(data_samples) if isinstance(data_samples, list) else data_samples
            # logged beside the loss, so tests can see how many processes trained
            world_size = torch.distributed.get_world_size() if torch.distributed.is_initialized(
            ) else 1
            return dict(
                loss=((pred - target)**2).mean(), world_size=torch.tensor(float(world_size)))
        if mode == 'predict':
            target = torch.stack(data_samples) if isinstance(data_samples, list) else data_samples
            return [dict(pred=p, target=t) for p, t in zip(pred, target)]
        return pred


@METRICS.register_module()
class ToyMSEMetric(BaseMetric):

    def process(self, data_batch, data_samples) -> None:
        for sample in data_samples:
            self.results.append(float(((sample['pred'] - sample['target'])**2).sum()))

    def compute_metrics(self, results) -> dict:
        return dict(mse=sum(results) / len(results), count=len(results))
