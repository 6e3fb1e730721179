"""A scene: the YAML schema (`config`), render-ready objects without Mitsuba (`prepare`), the
automatic camera (`framing`), and Mitsuba scenes built from them (`build`)."""
