"""Thin launcher so `python train.py fusion=concat` works from the repository root."""

from mammoth.training.train import main

if __name__ == "__main__":
    main()
