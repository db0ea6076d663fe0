"""Entry point of ``dmzoo.recipes.kitti_table`` in a source checkout (see that module)."""
from dmzoo.recipes.kitti_table import main

if __name__ == "__main__":
    main()
