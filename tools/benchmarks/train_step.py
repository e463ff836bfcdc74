"""Latency of one training iteration of a config on this machine, with an optional profile.

    python tools/benchmark.py train_step CONFIG [--iters 10] [--warmup 2] [--threads N]
        [--seed 0] [--profile [--profile-rows 25]] [--stages] [--json PATH]
        [--cfg-options k=v ...]

Method: the model, optimiser wrapper and train dataloader are built from the config as
``tools/train.py`` builds them; ``--warmup + --iters`` batches are loaded first (their loading
time is reported apart, it is the dataloader's share of an iteration), then every iteration is
``model.train_step(batch, optim_wrapper)`` (data preprocessor, forward, losses, backward,
optimiser step), timed with ``time.perf_counter``. Printed: the median and the quartiles of the
timed iterations, and with ``--profile`` the ``torch.profiler`` table of the timed iterations
sorted by self CPU time (where the time goes, op by op). ``--stages`` times the forward of the
model's modules two levels deep (``img_backbone``, ``occ_head.criterion``, the items of a
``ModuleList`` as one, ``occ_head.layers.*``, ...: wall time
between a module's forward pre- and post-hook, summed over its calls in an iteration, median
over the iterations); what the forwards leave of an iteration is the data preprocessor, the
backward and the optimiser step.
"""
import argparse
import os
import statistics
import time

import torch

from tools._launch import add_common_args, prepare_config


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Training-iteration latency of a config')
    parser.add_argument('config')
    parser.add_argument('--iters', type=int, default=10, help='timed iterations')
    parser.add_argument('--warmup', type=int, default=2, help='untimed iterations first')
    parser.add_argument('--threads', type=int, help='torch.set_num_threads (default: torch)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--profile', action='store_true', help='print the torch.profiler table')
    parser.add_argument('--profile-rows', type=int, default=25)
    parser.add_argument('--stages', action='store_true', help='forward time per module')
    parser.add_argument('--json', help='write the timings to this JSON file')
    add_common_args(parser)
    args = parser.parse_args(argv)
    if args.iters < 1 or args.warmup < 0:
        parser.error('--iters must be >= 1 and --warmup >= 0')
    return args


def build(cfg):
    """Model (train mode), optimiser wrapper and train dataloader of a config."""
    from mmdet3d.registry import MODELS
    from mmengine.optim import build_optim_wrapper
    from mmengine.registry import init_default_scope
    from mmengine.runner import Runner

    init_default_scope(cfg.get('default_scope', 'mmdet3d'))
    model = MODELS.build(cfg.model)
    model.init_weights()
    model.train()
    optim_wrapper = build_optim_wrapper(model, cfg.optim_wrapper)
    loader_cfg = dict(cfg.train_dataloader, num_workers=0, persistent_workers=False)
    return model, optim_wrapper, Runner.build_dataloader(loader_cfg, seed=cfg.get('seed', 0))


class StageTimer:
    """Forward wall time of a model's modules up to two levels deep, per iteration."""

    def __init__(self, model: torch.nn.Module) -> None:
        self.current, self.totals, self.handles = {}, {}, []
        lists = {name for name, m in model.named_modules() if isinstance(m, torch.nn.ModuleList)}
        for name, module in model.named_modules():
            parent = name.rpartition('.')[0]
            # the items of a ModuleList at the first two levels (decoder layers) count as one
            if parent in lists and parent.count('.') <= 1:
                name = f'{parent}.*'
            elif not name or name.count('.') > 1 or name in lists:
                continue
            self.handles.append(module.register_forward_pre_hook(self._start(name)))
            self.handles.append(module.register_forward_hook(self._stop(name)))

    def _start(self, name):

        def hook(module, args):
            self.current[name] = time.perf_counter()

        return hook

    def _stop(self, name):

        def hook(module, args, output):
            elapsed = time.perf_counter() - self.current.pop(name)
            self.iteration[name] = self.iteration.get(name, 0.0) + elapsed

        return hook

    def begin(self) -> None:
        self.iteration = {}

    def end(self) -> None:
        for name, elapsed in self.iteration.items():
            self.totals.setdefault(name, []).append(elapsed)

    def medians(self) -> dict:
        return {name: statistics.median(times) for name, times in self.totals.items()}

    def remove(self) -> None:
        for handle in self.handles:
            handle.remove()


def format_stages(medians: dict, step_median: float) -> str:
    top = sum(t for name, t in medians.items() if '.' not in name)
    lines = [
        f'forward per module (median s over the timed iterations; of the {step_median:.3f} s '
        f'step, the top-level forwards take {top:.3f} s, the rest is preprocessing, '
        'backward and the optimiser step):'
    ]
    for name, elapsed in medians.items():
        indent = '    ' * (1 + min(name.count('.'), 1))
        lines.append(f'{indent}{name:40s} {elapsed:7.3f}  {100 * elapsed / step_median:5.1f}%')
    return '\n'.join(lines)


def main(argv=None):
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = prepare_config(args)
    from mmengine.runner import set_random_seed
    set_random_seed(args.seed)
    model, optim_wrapper, loader = build(cfg)
    batches, load_times = [], []
    iterator = iter(loader)
    for _ in range(args.warmup + args.iters):
        start = time.perf_counter()
        batches.append(next(iterator))
        load_times.append(time.perf_counter() - start)
    for batch in batches[:args.warmup]:
        model.train_step(batch, optim_wrapper)
    times = []
    profiler = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) \
        if args.profile else None
    if profiler is not None:
        profiler.__enter__()
    stages = StageTimer(model) if args.stages else None
    for batch in batches[args.warmup:]:
        if stages is not None:
            stages.begin()
        start = time.perf_counter()
        model.train_step(batch, optim_wrapper)
        times.append(time.perf_counter() - start)
        if stages is not None:
            stages.end()
    if profiler is not None:
        profiler.__exit__(None, None, None)
        print(profiler.key_averages().table(
            sort_by='self_cpu_time_total', row_limit=args.profile_rows))
    quartiles = statistics.quantiles(times, n=4) if len(times) > 1 else times * 3
    result = dict(
        config=args.config,
        threads=torch.get_num_threads(),
        iters=args.iters,
        median_s=statistics.median(times),
        q1_s=quartiles[0],
        q3_s=quartiles[2],
        load_median_s=statistics.median(load_times),
        times_s=times)
    print(f'train_step {args.config}: median {result["median_s"]:.3f} s '
          f'(q1 {result["q1_s"]:.3f}, q3 {result["q3_s"]:.3f}) over {args.iters} iterations, '
          f'{result["threads"]} threads; data loading {result["load_median_s"]:.3f} s per batch '
          f'(pid {os.getpid()})')
    if stages is not None:
        stages.remove()
        result['stages_median_s'] = stages.medians()
        print(format_stages(result['stages_median_s'], result['median_s']))
    if args.json:
        from projects.spot_occ.atomic_files import write_json
        write_json(args.json, result)
    return result


if __name__ == '__main__':
    main()
