"""Entry point of ``dmzoo.recipes.backbone_ablation`` in a source checkout (see that module)."""
from dmzoo.recipes.backbone_ablation import main

if __name__ == "__main__":
    main()
