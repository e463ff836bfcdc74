# The SemanticKITTI-layout demo with twice the 3D width: encoder 64/96/128/192 (demo 32/48/64/96)
# and a 96-channel pyramid and head (demo 48; 3 heads of 32, the paper's head_dim, and
# 3 x 32 sine features), everything else the demo's (images, lift, 3 layers, 20 queries, 1200
# iterations). The demo fits its training frames no better than its held-out ones, while the mask
# grid holds the GT (README, Demo): this measures what 3D capacity buys. About 2.6x the demo's
# step on a 2-core CPU (3.4 s against 1.3 s per iteration as logged; the dense 3D convolutions
# on the 64x64x8 grid).
#   DATASET=kitti DEMO_CONFIG=configs/spot_occ_kitti_demo_wide.py make demo
_base_ = ['./spot_occ_kitti_demo.py']

embed_dims = 96
encoder_channels = (64, 96, 128, 192)
model = dict(
    sparse_encoder=dict(channels=encoder_channels),
    sparse_pyramid=dict(in_channels=encoder_channels, out_channels=embed_dims),
    occ_head=dict(embed_dims=embed_dims, ffn_dims=4 * embed_dims, num_pos_feats=embed_dims // 3))
