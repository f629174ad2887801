"""Weather and carbon-intensity forecast sources (``prosumer_daemon.ports.ForecastSource``):
Open-Meteo (``open_meteo``), Electricity Maps (``electricity_maps``), the CSV table
(``table``), and the forecast archive (``archive``). HTTP in ``http``, time handling in
``series``."""

from adapters.forecast.archive import SqlForecastArchive
from adapters.forecast.electricity_maps import ElectricityMapsCarbon
from adapters.forecast.open_meteo import OpenMeteoWeather, PvArray
from adapters.forecast.table import TableSource

__all__ = ["ElectricityMapsCarbon", "OpenMeteoWeather", "PvArray", "SqlForecastArchive",
           "TableSource"]
