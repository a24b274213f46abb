defaults:
  - schema_star
  - _self_
name: star
