# The living orchard (envs.config.PRESETS["living"]) in a breeze instead of windy
preset: living
wind: breeze
