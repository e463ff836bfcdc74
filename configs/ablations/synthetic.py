# The paper's ablations (sec. IV-D: Tables ablation_main, layer_consistency, ablation_rho,
# ablation_dn) on the synthetic demo worlds, as a grid for tools/ablation.py:
#
#   python tools/ablation.py configs/ablations/synthetic.py            # run what is missing
#   python tools/ablation.py configs/ablations/synthetic.py --report   # tables only
#
# Every run is the demo config of its dataset (the paper's model at demo size) trained for
# `max_iters` iterations with the schedule scaled to it, then tested on the held-out scenes with
# the per-layer masks kept (LM-IoU). The run sizes are chosen so that the whole grid (22 runs)
# takes about 100 minutes on a 2-core CPU. Latency is measured once per head design at the
# paper's head size (tools/benchmark.py head, one thread): it does not depend on the weights.
out = 'docs/results/synthetic_ablation.json'
work_root = 'work_dirs/ablation'
# the demo world, as tools/demo.sh makes it
data = dict(
    out='data/demo',
    args=[
        '--num-train', '40', '--num-val', '4', '--nuscenes-range-scale', '0.5', '--building-shell',
        '1.0'
    ])
datasets = dict(
    kitti=dict(config='configs/spot_occ_kitti_demo.py', max_iters=150, benchmark='kitti'),
    nuscenes=dict(config='configs/spot_occ_demo.py', max_iters=110, benchmark='nus'))

_head = 'model.occ_head.'
_masked = {_head + 'cross_attn_type': 'masked', _head + 'guidance_pooling': 'max'}
_no_dn = {_head + 'dn_cfg': None}
_dn = _head + 'dn_cfg.'
# attention: what tools/benchmark.py head times for this design; rho: SPOT's top-rho ratio
variants = dict(
    masked=dict(attention='masked', rho=None, dn=False, options={
        **_masked,
        **_no_dn
    }),
    spot=dict(attention='spot', rho=0.08, dn=False, options=_no_dn),
    masked_dn=dict(attention='masked', rho=None, dn=True, options=_masked),
    spot_dn=dict(attention='spot', rho=0.08, dn=True, options={}),  # the paper's model
    spot_dn_rho002=dict(attention='spot', rho=0.02, dn=True, options={_head + 'topk_ratio': 0.02}),
    spot_dn_rho004=dict(attention='spot', rho=0.04, dn=True, options={_head + 'topk_ratio': 0.04}),
    spot_dn_rho012=dict(attention='spot', rho=0.12, dn=True, options={_head + 'topk_ratio': 0.12}),
    spot_dn_no_label_noise=dict(
        attention='spot', rho=0.08, dn=True, options={_dn + 'label_noise_prob': 0.0}),
    spot_dn_no_feature_noise=dict(
        attention='spot', rho=0.08, dn=True, options={_dn + 'feature_noise_std': 0.0}),
    spot_dn_no_gt_guidance=dict(
        attention='spot', rho=0.08, dn=True, options={_dn + 'guidance': 'none'}))
# tables -> (datasets, variants, seeds); a run shared by two tables runs once
tables = dict(
    main=dict(
        datasets=['kitti', 'nuscenes'],
        variants=['masked', 'spot', 'masked_dn', 'spot_dn'],
        seeds=[0, 1]),
    rho=dict(
        datasets=['kitti'],
        variants=['spot_dn_rho002', 'spot_dn_rho004', 'spot_dn', 'spot_dn_rho012'],
        seeds=[0]),
    dn=dict(
        datasets=['kitti'],
        variants=[
            'spot_dn', 'spot_dn_no_label_noise', 'spot_dn_no_feature_noise',
            'spot_dn_no_gt_guidance'
        ],
        seeds=[0]))
benchmark = dict(repeats=3, warmup=1, threads=1)
