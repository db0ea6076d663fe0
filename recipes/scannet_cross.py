"""Entry point of ``dmzoo.recipes.scannet_cross`` in a source checkout (see that module)."""
from dmzoo.recipes.scannet_cross import main

if __name__ == "__main__":
    main()
