# The living orchard (envs.config.PRESETS["living"]) in calm air: compliant cladodes, live camera, gentle rule, enclosed scenes
preset: living
wind: calm
