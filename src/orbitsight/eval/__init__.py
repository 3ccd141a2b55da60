"""Evaluation: COCO AP through pycocotools, OKS, pose and shape errors."""
