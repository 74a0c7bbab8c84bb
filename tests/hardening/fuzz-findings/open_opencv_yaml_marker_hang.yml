%YAML:1.0
---L:1.0
---
-cols: 
--etres)0