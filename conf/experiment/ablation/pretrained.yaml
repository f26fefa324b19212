# @package _global_
# Table IV "Pretrained": ImageNet EfficientNet-B0 weights from a local file for RGB and thermal.
defaults:
  - override /encoder/rgb: efficientnet_b0_pretrained
  - override /encoder/thermal: efficientnet_b0_pretrained
experiment_name: ablation_pretrained
